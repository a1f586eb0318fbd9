// sparc::NeighbourAttention as an OpenVINO operation: multi-head attention of each query over its k
// neighbours' rows of a key and a value table, the rows read where they lie (nothing gathered).
//
//   q [Q, C] f32 (scaled by dh^-0.5), keys [R, C] f32, vals [R, C] f32, nbr_idx [Q, k] i64 or i32,
//   nbr_valid [Q, k] boolean; attribute heads, C % heads == 0  ->  out [Q, C] f32
//   per head h (channels h*dh .. (h+1)*dh, dh = C / heads):
//   out[i, h] = sum_j w[h, i, j] vals[nbr_idx[i, j], h],
//   w = softmax over j of (valid ? q[i, h] . keys[nbr_idx[i, j], h] : -1e4), times valid
//
// An invalid neighbour weighs exactly 0 and its rows are never read; a query without a valid neighbour
// gets 0. An index outside [0, R) is an error whatever its validity, as in the reference's Gather.
#pragma once

#include <openvino/op/op.hpp>

namespace sparc {

class NeighbourAttention : public ov::op::Op {
public:
    OPENVINO_OP("NeighbourAttention", "sparc");

    NeighbourAttention() = default;
    NeighbourAttention(const ov::OutputVector& args, int64_t heads);

    void validate_and_infer_types() override;
    std::shared_ptr<ov::Node> clone_with_new_inputs(const ov::OutputVector& new_args) const override;
    bool visit_attributes(ov::AttributeVisitor& visitor) override;
    bool evaluate(ov::TensorVector& outputs, const ov::TensorVector& inputs) const override;
    bool has_evaluate() const override;

private:
    int64_t m_heads = 1;  // attention heads; C / heads channels each
};

}  // namespace sparc
