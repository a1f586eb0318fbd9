// sparc::KNN as an OpenVINO operation: the k nearest valid keys of each query.
//
//   query [Q, 3] f32, keys [K, 3] f32, key_valid [K] boolean; attribute k <= K
//   -> idx [Q, k] i32, nbr_valid [Q, k] u8 (the ONNX node's int64 and bool through Converts,
//   extension.cpp)
//   d2[i, j] = valid[j] ? max(|q_i|^2 - 2 q_i . k_j + |k_j|^2, 0) : 1e10 (the ONNX body's formula, in
//   float32); idx the k smallest of each row, ascending, equal distances lower index first (ONNX
//   TopK); nbr_valid = d2 < 5e9, so a query with fewer than k valid keys gets invalid slots last.
//
// The distances of one query are computed into a row buffer and selected there: the [Q, K] matrix the
// body writes, and its TopK, are never materialised.
#pragma once

#include <openvino/op/op.hpp>

namespace sparc {

class KNN : public ov::op::Op {
public:
    OPENVINO_OP("KNN", "sparc");

    KNN() = default;
    KNN(const ov::OutputVector& args, int64_t k);

    void validate_and_infer_types() override;
    std::shared_ptr<ov::Node> clone_with_new_inputs(const ov::OutputVector& new_args) const override;
    bool visit_attributes(ov::AttributeVisitor& visitor) override;
    bool evaluate(ov::TensorVector& outputs, const ov::TensorVector& inputs) const override;
    bool has_evaluate() const override;

private:
    int64_t m_k = 1;  // neighbours per query
};

}  // namespace sparc
