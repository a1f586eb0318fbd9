// Element types the sparc operations accept where OpenVINO may hand them one of two.
#pragma once

#include <openvino/core/type/element_type.hpp>

namespace sparc {

// A validity flag: the ONNX node's bool, or the u8 the CPU plugin runs booleans as.
inline bool is_flag(const ov::element::Type& t) {
    return t == ov::element::boolean || t == ov::element::u8;
}

}  // namespace sparc
