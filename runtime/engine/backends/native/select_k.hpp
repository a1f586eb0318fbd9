// The k smallest values of a row in ONNX TopK's order (largest=0, sorted=1): ascending, and of equal
// values the lower index first. Shared by the sparc ops whose ONNX bodies end in such a TopK.
#pragma once

#include <cstddef>
#include <cstdint>

namespace sparc {

// The reference's distance of an invalid entry (it sorts after every valid one) and the threshold below
// which a selected entry is valid (sparc.ops.knn.INVALID_DISTANCE and half of it).
constexpr float INVALID = 1e10f, HALF_INVALID = 5e9f;

// Inserts (v, j) into the sorted list best_d/best_i of m < k entries, or in place of its last entry
// when m == k; a value equal to a listed one goes after it (j is the higher index). Returns the new m.
template <typename I>
inline size_t insert_sorted(float v, size_t j, float* best_d, I* best_i, size_t m, size_t k) {
    size_t pos = m < k ? m++ : k - 1;
    for (; pos > 0 && best_d[pos - 1] > v; --pos) {
        best_d[pos] = best_d[pos - 1];
        best_i[pos] = best_i[pos - 1];
    }
    best_d[pos] = v;
    best_i[pos] = static_cast<I>(j);
    return m;
}

// Whether any of d[0 .. B) is below `bound` (a fixed width, so the compiler makes it one vector compare).
template <size_t B>
inline bool any_below(const float* d, float bound) {
    bool any = false;
    for (size_t t = 0; t < B; ++t)
        any |= d[t] < bound;
    return any;
}

// best_d[0 .. k), best_i[0 .. k) <- the k smallest of d[0 .. n) and their indices (k <= n). Once the
// list is full, blocks of values are first compared with its last entry at once: most blocks hold no
// value that enters the list, and only the others are inserted one by one.
template <typename I>
inline void smallest_k(const float* d, size_t n, size_t k, float* best_d, I* best_i) {
    constexpr size_t B = 16;  // values per block (one AVX-512 register of floats)
    size_t m = 0, j = 0;
    for (; j < n && m < k; ++j)
        m = insert_sorted(d[j], j, best_d, best_i, m, k);
    for (; j + B <= n; j += B) {
        if (!any_below<B>(d + j, best_d[k - 1]))
            continue;
        for (size_t t = j; t < j + B; ++t)
            if (d[t] < best_d[k - 1])
                insert_sorted(d[t], t, best_d, best_i, k, k);
    }
    for (; j < n; ++j)
        if (d[j] < best_d[k - 1])
            insert_sorted(d[j], j, best_d, best_i, k, k);
}

}  // namespace sparc
