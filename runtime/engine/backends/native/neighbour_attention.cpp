#include "neighbour_attention.hpp"

#include <openvino/core/parallel.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include "element_types.hpp"

namespace sparc {
namespace {

constexpr size_t Q_IN = 0, KEYS = 1, VALS = 2, IDX = 3, VALID = 4;  // input ports, in the ONNX node's order
constexpr float MASKED_LOGIT = -1.0e4f;                             // the reference's masked logit

// p[0] = sum of p[0 .. 2W): halves added pairwise, each step's width a constant, so every step is one
// vector add held in registers (the order is fixed: the same sum on every call).
template <size_t W>
inline void fold(float* p) {
    for (size_t d = 0; d < W; ++d)
        p[d] += p[d + W];
    if constexpr (W > 1)
        fold<W / 2>(p);
}

// a . b over D channels (D a power of two): the products, then folded (a running sum would be one
// long dependency chain).
template <size_t D>
inline float dot_fixed(const float* a, const float* b) {
    float p[D];
    for (size_t d = 0; d < D; ++d)
        p[d] = a[d] * b[d];
    fold<D / 2>(p);
    return p[0];
}

inline float dot(const float* a, const float* b, size_t D) {
    switch (D) {
    case 16: return dot_fixed<16>(a, b);
    case 32: return dot_fixed<32>(a, b);
    case 64: return dot_fixed<64>(a, b);
    default: {
        float s = 0.0f;
        for (size_t d = 0; d < D; ++d)
            s += a[d] * b[d];
        return s;
    }
    }
}

inline void axpy(float w, const float* row, float* acc, size_t D) {
    for (size_t d = 0; d < D; ++d)
        acc[d] += w * row[d];
}

// One head's masked softmax over the K neighbours, in place: logits -> weights (invalid ones exactly 0).
inline void masked_softmax(float* x, const uint8_t* valid, size_t K) {
    float top = MASKED_LOGIT;
    for (size_t j = 0; j < K; ++j)
        top = std::max(top, valid[j] ? x[j] : MASKED_LOGIT);
    float sum = 0.0f;
    for (size_t j = 0; j < K; ++j) {
        x[j] = std::exp((valid[j] ? x[j] : MASKED_LOGIT) - top);
        sum += x[j];
    }
    for (size_t j = 0; j < K; ++j)
        x[j] = valid[j] ? x[j] / sum : 0.0f;
}

template <typename I>
void check_indices(const I* idx, size_t Q, size_t K, size_t R) {
    for (size_t i = 0; i < Q * K; ++i) {
        if (idx[i] < 0 || static_cast<size_t>(idx[i]) >= R) {
            OPENVINO_THROW("sparc::NeighbourAttention: nbr_idx[", i / K, ", ", i % K, "] = ",
                           static_cast<int64_t>(idx[i]), " is outside the tables' ", R,
                           " rows; the indices must lie in [0, R) (re-export, or check the neighbour search)");
        }
    }
}

struct Shapes {
    size_t Q, R, C, K, H;
};

// One query: every head's logits over its valid neighbours (each key row read once for all heads), the
// softmax per head, then the values' rows added with the weights. `w` is [H, K] scratch.
template <typename I>
void one_query(const float* q, const float* keys, const float* vals, const I* idx, const uint8_t* valid,
               float* out, float* w, const Shapes& s) {
    const size_t D = s.C / s.H;
    for (size_t j = 0; j < s.K; ++j) {
        if (!valid[j])
            continue;
        const float* row = keys + static_cast<size_t>(idx[j]) * s.C;
        for (size_t h = 0; h < s.H; ++h)
            w[h * s.K + j] = dot(q + h * D, row + h * D, D);
    }
    for (size_t h = 0; h < s.H; ++h)
        masked_softmax(w + h * s.K, valid, s.K);
    std::fill(out, out + s.C, 0.0f);
    for (size_t j = 0; j < s.K; ++j) {
        if (!valid[j])
            continue;
        const float* row = vals + static_cast<size_t>(idx[j]) * s.C;
        for (size_t h = 0; h < s.H; ++h)
            axpy(w[h * s.K + j], row + h * D, out + h * D, D);
    }
}

// Queries split over OpenVINO's threads (the compiled model's INFERENCE_NUM_THREADS arena).
template <typename I>
void attention(const float* q, const float* keys, const float* vals, const I* idx, const uint8_t* valid, float* out,
               const Shapes& s) {
    check_indices(idx, s.Q, s.K, s.R);
    ov::parallel_nt(0, [&](const int ithr, const int nthr) {
        std::vector<float> w(s.H * s.K);  // this thread's [H, K] weights
        size_t start = 0, end = 0;
        ov::splitter(s.Q, nthr, ithr, start, end);
        for (size_t i = start; i < end; ++i)
            one_query(q + i * s.C, keys, vals, idx + i * s.K, valid + i * s.K, out + i * s.C, w.data(), s);
    });
}

}  // namespace

NeighbourAttention::NeighbourAttention(const ov::OutputVector& args, int64_t heads) : Op(args), m_heads(heads) {
    constructor_validate_and_infer_types();
}

void NeighbourAttention::validate_and_infer_types() {
    NODE_VALIDATION_CHECK(this, get_input_size() == 5, "takes q, keys, vals, nbr_idx, nbr_valid; got ",
                          get_input_size(), " inputs");
    NODE_VALIDATION_CHECK(this, m_heads > 0, "wants heads > 0, got ", m_heads);
    const auto& q = get_input_partial_shape(Q_IN);
    const auto& vals = get_input_partial_shape(VALS);
    NODE_VALIDATION_CHECK(this,
                          q.rank().compatible(2) && get_input_partial_shape(KEYS).rank().compatible(2) &&
                              vals.rank().compatible(2) && get_input_partial_shape(IDX).rank().compatible(2) &&
                              get_input_partial_shape(VALID).rank().compatible(2),
                          "wants q [Q, C], keys and vals [R, C], nbr_idx and nbr_valid [Q, k]");
    const auto& itype = get_input_element_type(IDX);
    NODE_VALIDATION_CHECK(this, itype.is_dynamic() || itype == ov::element::i64 || itype == ov::element::i32,
                          "nbr_idx must be int64 or int32, got ", itype);
    ov::PartialShape out{ov::Dimension::dynamic(), ov::Dimension::dynamic()};
    if (q.rank().is_static())
        out[0] = q[0];
    if (vals.rank().is_static())
        out[1] = vals[1];
    set_output_type(0, get_input_element_type(VALS), out);
}

std::shared_ptr<ov::Node> NeighbourAttention::clone_with_new_inputs(const ov::OutputVector& new_args) const {
    check_new_args_count(this, new_args);
    return std::make_shared<NeighbourAttention>(new_args, m_heads);
}

bool NeighbourAttention::visit_attributes(ov::AttributeVisitor& visitor) {
    visitor.on_attribute("heads", m_heads);
    return true;
}

bool NeighbourAttention::has_evaluate() const {
    const auto itype = get_input_element_type(IDX);
    return get_input_element_type(Q_IN) == ov::element::f32 && get_input_element_type(KEYS) == ov::element::f32 &&
           get_input_element_type(VALS) == ov::element::f32 && is_flag(get_input_element_type(VALID)) &&
           (itype == ov::element::i64 || itype == ov::element::i32);
}

bool NeighbourAttention::evaluate(ov::TensorVector& outputs, const ov::TensorVector& inputs) const {
    const auto qs = inputs[Q_IN].get_shape(), ks = inputs[KEYS].get_shape(), vs = inputs[VALS].get_shape();
    const auto is = inputs[IDX].get_shape(), ms = inputs[VALID].get_shape();
    const Shapes s{qs[0], ks[0], qs[1], is[1], static_cast<size_t>(m_heads)};
    OPENVINO_ASSERT(ks == vs && ks[1] == s.C && is[0] == s.Q && ms == is && s.C % s.H == 0,
                    "sparc::NeighbourAttention: q ", qs, ", keys ", ks, ", vals ", vs, ", nbr_idx ", is,
                    ", nbr_valid ", ms, " do not fit [Q, C], [R, C], [R, C], [Q, k], [Q, k] with C % heads == 0 (heads ",
                    m_heads, ")");
    outputs[0].set_shape({s.Q, s.C});
    float* out = outputs[0].data<float>();
    const float* q = inputs[Q_IN].data<const float>();
    const float* keys = inputs[KEYS].data<const float>();
    const float* vals = inputs[VALS].data<const float>();
    const auto* valid = static_cast<const uint8_t*>(inputs[VALID].data());
    if (inputs[IDX].get_element_type() == ov::element::i64)
        attention(q, keys, vals, inputs[IDX].data<const int64_t>(), valid, out, s);
    else
        attention(q, keys, vals, inputs[IDX].data<const int32_t>(), valid, out, s);
    return true;
}

}  // namespace sparc
