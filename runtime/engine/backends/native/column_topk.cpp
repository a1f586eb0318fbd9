#include "column_topk.hpp"

#include <openvino/core/parallel.hpp>

#include <cmath>
#include <cstdint>
#include <vector>

#include "element_types.hpp"
#include "select_k.hpp"

namespace sparc {
namespace {

constexpr size_t U = 0, VALID = 1, CENTERS = 2;        // input ports, in the ONNX node's order

struct Shapes {
    size_t N, P, W, k;
};

// One (view, column) row: the distances of the view's points to the column centre into `row`, then its
// k smallest.
void one_column(const float* u, const uint8_t* valid, float center, float* row, float* best_d, int32_t* idx,
                uint8_t* sel_valid, const Shapes& s) {
    for (size_t p = 0; p < s.P; ++p)
        row[p] = valid[p] ? std::fabs(u[p] - center) : INVALID;
    smallest_k(row, s.P, s.k, best_d, idx);
    for (size_t j = 0; j < s.k; ++j)
        sel_valid[j] = best_d[j] < HALF_INVALID;
}

// The N * W rows split over OpenVINO's threads (the compiled model's INFERENCE_NUM_THREADS arena).
void column_topk(const float* u, const uint8_t* valid, const float* centers, int32_t* idx, uint8_t* sel_valid,
                 const Shapes& s) {
    ov::parallel_nt(0, [&](const int ithr, const int nthr) {
        std::vector<float> row(s.P), best_d(s.k);  // this thread's distances and selected ones
        size_t start = 0, end = 0;
        ov::splitter(s.N * s.W, nthr, ithr, start, end);
        for (size_t r = start; r < end; ++r) {
            const size_t n = r / s.W, w = r % s.W;
            one_column(u + n * s.P, valid + n * s.P, centers[w], row.data(), best_d.data(), idx + r * s.k,
                       sel_valid + r * s.k, s);
        }
    });
}

}  // namespace

ColumnTopK::ColumnTopK(const ov::OutputVector& args, int64_t k) : Op(args), m_k(k) {
    constructor_validate_and_infer_types();
}

void ColumnTopK::validate_and_infer_types() {
    NODE_VALIDATION_CHECK(this, get_input_size() == 3, "takes u, valid, centers; got ", get_input_size(),
                          " inputs");
    NODE_VALIDATION_CHECK(this, m_k > 0, "wants k > 0, got ", m_k);
    const auto& u = get_input_partial_shape(U);
    const auto& centers = get_input_partial_shape(CENTERS);
    NODE_VALIDATION_CHECK(this,
                          u.rank().compatible(2) && get_input_partial_shape(VALID).rank().compatible(2) &&
                              centers.rank().compatible(1),
                          "wants u [N, P], valid [N, P], centers [W]");
    if (u.rank().is_static() && u[1].is_static())
        NODE_VALIDATION_CHECK(this, m_k <= u[1].get_length(), "wants k <= P points, got k ", m_k, " of ", u[1]);
    ov::PartialShape out{u.rank().is_static() ? u[0] : ov::Dimension::dynamic(),
                         centers.rank().is_static() ? centers[0] : ov::Dimension::dynamic(), m_k};
    set_output_type(0, ov::element::i32, out);
    set_output_type(1, ov::element::u8, out);
}

std::shared_ptr<ov::Node> ColumnTopK::clone_with_new_inputs(const ov::OutputVector& new_args) const {
    check_new_args_count(this, new_args);
    return std::make_shared<ColumnTopK>(new_args, m_k);
}

bool ColumnTopK::visit_attributes(ov::AttributeVisitor& visitor) {
    visitor.on_attribute("k", m_k);
    return true;
}

bool ColumnTopK::has_evaluate() const {
    return get_input_element_type(U) == ov::element::f32 && is_flag(get_input_element_type(VALID)) &&
           get_input_element_type(CENTERS) == ov::element::f32;
}

bool ColumnTopK::evaluate(ov::TensorVector& outputs, const ov::TensorVector& inputs) const {
    const auto us = inputs[U].get_shape(), vs = inputs[VALID].get_shape(), cs = inputs[CENTERS].get_shape();
    const Shapes s{us[0], us[1], cs[0], static_cast<size_t>(m_k)};
    OPENVINO_ASSERT(vs == us && cs.size() == 1 && s.k <= s.P, "sparc::ColumnTopK: u ", us, ", valid ", vs,
                    ", centers ", cs, " do not fit [N, P], [N, P], [W] with k <= P (k ", m_k, ")");
    outputs[0].set_shape({s.N, s.W, s.k});
    outputs[1].set_shape({s.N, s.W, s.k});
    column_topk(inputs[U].data<const float>(), static_cast<const uint8_t*>(inputs[VALID].data()),
                inputs[CENTERS].data<const float>(), outputs[0].data<int32_t>(),
                static_cast<uint8_t*>(outputs[1].data()), s);
    return true;
}

}  // namespace sparc
