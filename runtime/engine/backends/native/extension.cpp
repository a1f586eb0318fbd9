// The sparc OpenVINO extension library: the operations, and the ONNX frontend's mapping of the
// export's `sparc`-domain nodes onto them (inputs in the node's order, attributes by their ONNX names).
#include <openvino/core/extension.hpp>
#include <openvino/core/op_extension.hpp>
#include <openvino/frontend/onnx/extension/conversion.hpp>
#include <openvino/frontend/onnx/extension/op.hpp>
#include <openvino/op/constant.hpp>
#include <openvino/op/convert.hpp>
#include <openvino/op/not_equal.hpp>

#include "bilinear_bag_sum.hpp"
#include "column_topk.hpp"
#include "grouped_bag_sum.hpp"
#include "knn.hpp"
#include "neighbour_attention.hpp"

namespace {

// KNN and ColumnTopK write their indices as int32 and their flags as u8: OpenVINO's CPU plugin runs int64
// as int32 and booleans as u8 but cannot retype a custom operation's outputs, so the node gets the int64
// its ONNX node declares through a Convert (folded away by the plugin's precision pass) and the bool
// through a NotEqual 0. Not a Convert: the plugin wired a folded u8 -> bool Convert of the second
// output to the first (measured: a flag read False wherever that slot's index was 0).
template <typename Op>
ov::OutputVector with_onnx_types(const ov::frontend::NodeContext& node) {
    ov::OutputVector args;
    for (size_t i = 0; i < node.get_input_size(); ++i)
        args.push_back(node.get_input(static_cast<int>(i)));
    auto op = std::make_shared<Op>(args, node.get_attribute<int64_t>("k"));
    return {std::make_shared<ov::op::v0::Convert>(op->output(0), ov::element::i64),
            std::make_shared<ov::op::v1::NotEqual>(
                op->output(1), ov::op::v0::Constant::create(ov::element::u8, ov::Shape{}, {0}))};
}

}  // namespace

OPENVINO_CREATE_EXTENSIONS(std::vector<ov::Extension::Ptr>({
    std::make_shared<ov::OpExtension<sparc::GroupedBagSum>>(),
    std::make_shared<ov::frontend::onnx::OpExtension<sparc::GroupedBagSum>>("GroupedBagSum", "sparc"),
    std::make_shared<ov::OpExtension<sparc::BilinearBagSum>>(),
    std::make_shared<ov::frontend::onnx::OpExtension<sparc::BilinearBagSum>>(
        "BilinearBagSum", "sparc",
        std::map<std::string, std::string>{
            {"offset", "offset"}, {"height", "height"}, {"width", "width"}, {"cams", "cams"}}),
    std::make_shared<ov::OpExtension<sparc::NeighbourAttention>>(),
    std::make_shared<ov::frontend::onnx::OpExtension<sparc::NeighbourAttention>>(
        "NeighbourAttention", "sparc", std::map<std::string, std::string>{{"heads", "heads"}}),
    std::make_shared<ov::OpExtension<sparc::KNN>>(),
    std::make_shared<ov::frontend::onnx::ConversionExtension>("KNN", "sparc", with_onnx_types<sparc::KNN>),
    std::make_shared<ov::OpExtension<sparc::ColumnTopK>>(),
    std::make_shared<ov::frontend::onnx::ConversionExtension>("ColumnTopK", "sparc",
                                                              with_onnx_types<sparc::ColumnTopK>),
}));
