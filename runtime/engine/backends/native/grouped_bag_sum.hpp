// sparc::GroupedBagSum as an OpenVINO operation: per group of C/G channels, the weighted sum of the
// table rows a bag selects, each sampled row read once where it lies.
//
//   table [R, C] f32, idx [B, S] i64 or i32, weights [B, G, S] f32, C % G == 0  ->  out [B, C] f32
//   out[b, g*D + d] = sum_s weights[b, g, s] * table[idx[b, s], g*D + d],  D = C / G
//
// Samples whose weight is zero are skipped (never read); an index outside [0, R) is an error whatever
// its weight, as in the reference (torch embedding_bag) and the ONNX body's Gather.
#pragma once

#include <openvino/op/op.hpp>

namespace sparc {

class GroupedBagSum : public ov::op::Op {
public:
    OPENVINO_OP("GroupedBagSum", "sparc");

    GroupedBagSum() = default;
    GroupedBagSum(const ov::Output<ov::Node>& table,
                  const ov::Output<ov::Node>& idx,
                  const ov::Output<ov::Node>& weights);

    void validate_and_infer_types() override;
    std::shared_ptr<ov::Node> clone_with_new_inputs(const ov::OutputVector& new_args) const override;
    bool visit_attributes(ov::AttributeVisitor& visitor) override;
    bool evaluate(ov::TensorVector& outputs, const ov::TensorVector& inputs) const override;
    bool has_evaluate() const override;
};

}  // namespace sparc
