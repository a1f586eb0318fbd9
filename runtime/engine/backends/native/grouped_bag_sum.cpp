#include "grouped_bag_sum.hpp"

#include <openvino/core/parallel.hpp>

#include <cstdint>
#include <string>

namespace sparc {
namespace {

constexpr size_t TABLE = 0, IDX = 1, WEIGHTS = 2;  // input ports, in the ONNX node's order

// One group of one bag: acc[d] = sum_s w[s] * rows[idx[s] * stride + d]. `rows` points at the group's
// first channel; D fixed at compile time keeps the accumulator in registers.
template <size_t D, typename I>
inline void group_sum_fixed(const float* rows, size_t stride, const I* idx, const float* w, size_t S, float* out) {
    float acc[D] = {};
    for (size_t s = 0; s < S; ++s) {
        const float ws = w[s];
        if (ws == 0.0f)
            continue;  // a zero-weight sample: its row is never read
        const float* row = rows + static_cast<size_t>(idx[s]) * stride;
        for (size_t d = 0; d < D; ++d)
            acc[d] += ws * row[d];
    }
    for (size_t d = 0; d < D; ++d)
        out[d] = acc[d];
}

// The same for any D (the accumulator is the output row itself, in L1).
template <typename I>
inline void group_sum_any(const float* rows, size_t stride, const I* idx, const float* w, size_t S, size_t D,
                          float* out) {
    for (size_t d = 0; d < D; ++d)
        out[d] = 0.0f;
    for (size_t s = 0; s < S; ++s) {
        const float ws = w[s];
        if (ws == 0.0f)
            continue;
        const float* row = rows + static_cast<size_t>(idx[s]) * stride;
        for (size_t d = 0; d < D; ++d)
            out[d] += ws * row[d];
    }
}

template <typename I>
void check_indices(const I* idx, size_t B, size_t S, size_t R) {
    for (size_t i = 0; i < B * S; ++i) {
        if (idx[i] < 0 || static_cast<size_t>(idx[i]) >= R) {
            OPENVINO_THROW("sparc::GroupedBagSum: idx[", i / S, ", ", i % S, "] = ", static_cast<int64_t>(idx[i]),
                           " is outside the table's ", R,
                           " rows; the indices must lie in [0, R) (re-export, or check the sampling)");
        }
    }
}

// Bags split over OpenVINO's threads (the compiled model's INFERENCE_NUM_THREADS arena).
template <typename I>
void bag_sum(const float* table, const I* idx, const float* w, float* out, size_t R, size_t C, size_t B, size_t G,
             size_t S) {
    check_indices(idx, B, S, R);
    const size_t D = C / G;
    ov::parallel_for(B, [&](size_t b) {
        const I* bag = idx + b * S;  // (S,)
        for (size_t g = 0; g < G; ++g) {
            const float* wg = w + (b * G + g) * S;  // (S,)
            float* og = out + b * C + g * D;        // (D,)
            const float* rows = table + g * D;      // the group's channels of row 0
            switch (D) {
            case 16: group_sum_fixed<16>(rows, C, bag, wg, S, og); break;
            case 32: group_sum_fixed<32>(rows, C, bag, wg, S, og); break;
            case 64: group_sum_fixed<64>(rows, C, bag, wg, S, og); break;
            default: group_sum_any(rows, C, bag, wg, S, D, og);
            }
        }
    });
}

}  // namespace

GroupedBagSum::GroupedBagSum(const ov::Output<ov::Node>& table,
                             const ov::Output<ov::Node>& idx,
                             const ov::Output<ov::Node>& weights)
    : Op({table, idx, weights}) {
    constructor_validate_and_infer_types();
}

void GroupedBagSum::validate_and_infer_types() {
    NODE_VALIDATION_CHECK(this, get_input_size() == 3, "takes table, idx, weights; got ", get_input_size(), " inputs");
    const auto& table = get_input_partial_shape(TABLE);
    const auto& idx = get_input_partial_shape(IDX);
    const auto& weights = get_input_partial_shape(WEIGHTS);
    NODE_VALIDATION_CHECK(this, table.rank().compatible(2) && idx.rank().compatible(2) && weights.rank().compatible(3),
                          "wants table [R, C], idx [B, S], weights [B, G, S]; got ", table, ", ", idx, ", ", weights);
    const auto& itype = get_input_element_type(IDX);
    NODE_VALIDATION_CHECK(this, itype.is_dynamic() || itype == ov::element::i64 || itype == ov::element::i32,
                          "idx must be int64 or int32, got ", itype);
    ov::PartialShape out{ov::Dimension::dynamic(), ov::Dimension::dynamic()};
    if (idx.rank().is_static())
        out[0] = idx[0];
    if (table.rank().is_static())
        out[1] = table[1];
    set_output_type(0, get_input_element_type(TABLE), out);
}

std::shared_ptr<ov::Node> GroupedBagSum::clone_with_new_inputs(const ov::OutputVector& new_args) const {
    check_new_args_count(this, new_args);
    return std::make_shared<GroupedBagSum>(new_args.at(TABLE), new_args.at(IDX), new_args.at(WEIGHTS));
}

bool GroupedBagSum::visit_attributes(ov::AttributeVisitor&) {
    return true;  // no attributes
}

bool GroupedBagSum::has_evaluate() const {
    const auto itype = get_input_element_type(IDX);
    return get_input_element_type(TABLE) == ov::element::f32 && get_input_element_type(WEIGHTS) == ov::element::f32 &&
           (itype == ov::element::i64 || itype == ov::element::i32);
}

bool GroupedBagSum::evaluate(ov::TensorVector& outputs, const ov::TensorVector& inputs) const {
    const auto& table = inputs[TABLE];
    const auto& idx = inputs[IDX];
    const auto& weights = inputs[WEIGHTS];
    const auto ts = table.get_shape(), is = idx.get_shape(), ws = weights.get_shape();
    const size_t R = ts[0], C = ts[1], B = is[0], S = is[1], G = ws[1];
    OPENVINO_ASSERT(ws[0] == B && ws[2] == S && G > 0 && C % G == 0, "sparc::GroupedBagSum: table ", ts, ", idx ",
                    is, ", weights ", ws, " do not fit [R, C], [B, S], [B, G, S] with C % G == 0");
    outputs[0].set_shape({B, C});
    float* out = outputs[0].data<float>();
    if (idx.get_element_type() == ov::element::i64)
        bag_sum(table.data<const float>(), idx.data<const int64_t>(), weights.data<const float>(), out, R, C, B, G, S);
    else
        bag_sum(table.data<const float>(), idx.data<const int32_t>(), weights.data<const float>(), out, R, C, B, G, S);
    return true;
}

}  // namespace sparc
