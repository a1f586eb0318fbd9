// sparc::ColumnTopK as an OpenVINO operation: per view and image column, the k valid points nearest
// the column centre.
//
//   u [N, P] f32 (each point's horizontal image coordinate in each view), valid [N, P] boolean,
//   centers [W] f32; attribute k <= P  ->  idx [N, W, k] i32, sel_valid [N, W, k] u8 (the ONNX node's
//   int64 and bool through Converts, extension.cpp)
//   dist[n, w, p] = valid[n, p] ? |u[n, p] - centers[w]| : 1e10; idx the k smallest along p, ascending,
//   equal distances lower index first (ONNX TopK); sel_valid = dist < 5e9.
//
// Each (view, column) row of distances is computed into a buffer and selected there: the [N, W, P]
// tensor the body writes, and its TopK, are never materialised.
#pragma once

#include <openvino/op/op.hpp>

namespace sparc {

class ColumnTopK : public ov::op::Op {
public:
    OPENVINO_OP("ColumnTopK", "sparc");

    ColumnTopK() = default;
    ColumnTopK(const ov::OutputVector& args, int64_t k);

    void validate_and_infer_types() override;
    std::shared_ptr<ov::Node> clone_with_new_inputs(const ov::OutputVector& new_args) const override;
    bool visit_attributes(ov::AttributeVisitor& visitor) override;
    bool evaluate(ov::TensorVector& outputs, const ov::TensorVector& inputs) const override;
    bool has_evaluate() const override;

private:
    int64_t m_k = 1;  // points per column
};

}  // namespace sparc
