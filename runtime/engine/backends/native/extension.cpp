// The sparc OpenVINO extension library: the operations, and the ONNX frontend's mapping of the
// export's `sparc`-domain nodes onto them (inputs in the node's order, attributes by their ONNX names).
#include <openvino/core/extension.hpp>
#include <openvino/core/op_extension.hpp>
#include <openvino/frontend/onnx/extension/op.hpp>

#include "bilinear_bag_sum.hpp"
#include "grouped_bag_sum.hpp"
#include "neighbour_attention.hpp"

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
}));
