// sparc::BilinearBagSum as an OpenVINO operation: per group of C/G channels, the weighted sum of
// bilinear samples of one feature level, each sample's four corner rows read once where they lie.
//
//   table [R, C] f32: rows (view, x, y) of the level's column-major [cams, width, height] maps, from
//         row `offset`;
//   uv [B, S, 2] f32 in [0, 1] of the view (u along the width); view [B, S] i64 or i32;
//   weights [B, G, S] f32, C % G == 0  ->  out [B, C] f32
//   out[b, g*D + d] = sum_s weights[b, g, s] * sample(view[b, s], uv[b, s])[g*D + d],  D = C / G
//
// `sample` is grid_sample(align_corners=False, padding zeros): pixel x = u * width - 0.5, the four
// corners floor(x), floor(x) + 1 (and likewise y) weighted bilinearly, a corner off the map weighing
// nothing. Samples whose group weights are all zero, and corners off the map, are never read. A view
// outside [0, cams) is an error, as the reference's table rows would be outside the level.
#pragma once

#include <openvino/op/op.hpp>

namespace sparc {

class BilinearBagSum : public ov::op::Op {
public:
    OPENVINO_OP("BilinearBagSum", "sparc");

    BilinearBagSum() = default;
    BilinearBagSum(const ov::Output<ov::Node>& table,
                   const ov::Output<ov::Node>& uv,
                   const ov::Output<ov::Node>& view,
                   const ov::Output<ov::Node>& weights,
                   int64_t offset,
                   int64_t height,
                   int64_t width,
                   int64_t cams);

    void validate_and_infer_types() override;
    std::shared_ptr<ov::Node> clone_with_new_inputs(const ov::OutputVector& new_args) const override;
    bool visit_attributes(ov::AttributeVisitor& visitor) override;
    bool evaluate(ov::TensorVector& outputs, const ov::TensorVector& inputs) const override;
    bool has_evaluate() const override;

private:
    int64_t m_offset = 0;  // the level's first table row
    int64_t m_height = 0;  // the level's map height H (rows per x column)
    int64_t m_width = 0;   // the level's map width W
    int64_t m_cams = 0;    // views in the level
};

}  // namespace sparc
