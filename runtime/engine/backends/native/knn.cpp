#include "knn.hpp"

#include <openvino/core/parallel.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "element_types.hpp"
#include "select_k.hpp"

namespace sparc {
namespace {

constexpr size_t QUERY = 0, KEYS = 1, KEY_VALID = 2;  // input ports, in the ONNX node's order

// The reference's rounding (torch, and OpenVINO's run of the body), which the neighbours' order near a
// tie depends on: squares rounded one by one and added left to right (this file is compiled without
// FP contraction, CMakeLists.txt), the dot product as its matmul computes it, a chain of fused
// multiply-adds. On a recorded frame's 2,048 x 2,048 distances (emulated in numpy) this form equals
// torch's float32 distances everywhere, where fused squares differ in 6% of the norms and separately
// rounded products in 3% of the dot products; compiled with contraction, the kernel put 4 of that
// frame's 32,768 neighbour slots in another order, and the export's validation failed the encoder.
inline float sq_norm(const float* p) {
    return p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
}

inline float dot3(float qx, float qy, float qz, float x, float y, float z) {
    return std::fma(qz, z, std::fma(qy, y, qx * x));
}

struct Shapes {
    size_t Q, K, k;
};

// The keys as columns (x, y, z, |k|^2), so that a query's distances are one unit-stride vector loop.
struct KeyColumns {
    std::vector<float> x, y, z, norm;
    explicit KeyColumns(const float* keys, size_t K) : x(K), y(K), z(K), norm(K) {
        for (size_t j = 0; j < K; ++j) {
            x[j] = keys[3 * j], y[j] = keys[3 * j + 1], z[j] = keys[3 * j + 2];
            norm[j] = sq_norm(keys + 3 * j);
        }
    }
};

// One query's squared distances to every key (the body's |q|^2 - 2 q.k + |k|^2, clamped at 0; invalid
// keys INVALID) into `row`, then its k smallest.
void one_query(const float* q, const KeyColumns& kc, const uint8_t* valid, float* row, float* best_d, int32_t* idx,
               uint8_t* nbr_valid, const Shapes& s) {
    const float qn = sq_norm(q), qx = q[0], qy = q[1], qz = q[2];
    const float *x = kc.x.data(), *y = kc.y.data(), *z = kc.z.data(), *norm = kc.norm.data();
    for (size_t j = 0; j < s.K; ++j) {
        const float cross = dot3(qx, qy, qz, x[j], y[j], z[j]);
        const float d2 = std::max(qn - 2.0f * cross + norm[j], 0.0f);
        row[j] = valid[j] ? d2 : INVALID;
    }
    smallest_k(row, s.K, s.k, best_d, idx);
    for (size_t j = 0; j < s.k; ++j)
        nbr_valid[j] = best_d[j] < HALF_INVALID;
}

// Queries split over OpenVINO's threads (the compiled model's INFERENCE_NUM_THREADS arena).
void knn(const float* query, const float* keys, const uint8_t* valid, int32_t* idx, uint8_t* nbr_valid,
         const Shapes& s) {
    const KeyColumns kc(keys, s.K);
    ov::parallel_nt(0, [&](const int ithr, const int nthr) {
        std::vector<float> row(s.K), best_d(s.k);  // this thread's distances and selected ones
        size_t start = 0, end = 0;
        ov::splitter(s.Q, nthr, ithr, start, end);
        for (size_t i = start; i < end; ++i)
            one_query(query + 3 * i, kc, valid, row.data(), best_d.data(), idx + i * s.k, nbr_valid + i * s.k, s);
    });
}

}  // namespace

KNN::KNN(const ov::OutputVector& args, int64_t k) : Op(args), m_k(k) {
    constructor_validate_and_infer_types();
}

void KNN::validate_and_infer_types() {
    NODE_VALIDATION_CHECK(this, get_input_size() == 3, "takes query, keys, key_valid; got ", get_input_size(),
                          " inputs");
    NODE_VALIDATION_CHECK(this, m_k > 0, "wants k > 0, got ", m_k);
    const auto& q = get_input_partial_shape(QUERY);
    const auto& keys = get_input_partial_shape(KEYS);
    NODE_VALIDATION_CHECK(this,
                          q.rank().compatible(2) && keys.rank().compatible(2) &&
                              get_input_partial_shape(KEY_VALID).rank().compatible(1),
                          "wants query [Q, 3], keys [K, 3], key_valid [K]");
    if (keys.rank().is_static() && keys[0].is_static())
        NODE_VALIDATION_CHECK(this, m_k <= keys[0].get_length(), "wants k <= K keys, got k ", m_k, " of ",
                              keys[0]);
    ov::PartialShape out{q.rank().is_static() ? q[0] : ov::Dimension::dynamic(), m_k};
    set_output_type(0, ov::element::i32, out);
    set_output_type(1, ov::element::u8, out);
}

std::shared_ptr<ov::Node> KNN::clone_with_new_inputs(const ov::OutputVector& new_args) const {
    check_new_args_count(this, new_args);
    return std::make_shared<KNN>(new_args, m_k);
}

bool KNN::visit_attributes(ov::AttributeVisitor& visitor) {
    visitor.on_attribute("k", m_k);
    return true;
}

bool KNN::has_evaluate() const {
    return get_input_element_type(QUERY) == ov::element::f32 && get_input_element_type(KEYS) == ov::element::f32 &&
           is_flag(get_input_element_type(KEY_VALID));
}

bool KNN::evaluate(ov::TensorVector& outputs, const ov::TensorVector& inputs) const {
    const auto qs = inputs[QUERY].get_shape(), ks = inputs[KEYS].get_shape(), vs = inputs[KEY_VALID].get_shape();
    const Shapes s{qs[0], ks[0], static_cast<size_t>(m_k)};
    OPENVINO_ASSERT(qs[1] == 3 && ks[1] == 3 && vs.size() == 1 && vs[0] == s.K && s.k <= s.K,
                    "sparc::KNN: query ", qs, ", keys ", ks, ", key_valid ", vs,
                    " do not fit [Q, 3], [K, 3], [K] with k <= K (k ", m_k, ")");
    outputs[0].set_shape({s.Q, s.k});
    outputs[1].set_shape({s.Q, s.k});
    knn(inputs[QUERY].data<const float>(), inputs[KEYS].data<const float>(),
        static_cast<const uint8_t*>(inputs[KEY_VALID].data()), outputs[0].data<int32_t>(),
        static_cast<uint8_t*>(outputs[1].data()), s);
    return true;
}

}  // namespace sparc
