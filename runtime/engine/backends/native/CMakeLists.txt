# The sparc OpenVINO extension library, built against the openvino wheel's own headers and CMake
# config: cmake -S . -B build -DOpenVINO_DIR=$(python -c "import openvino.utils as u; print(u.get_cmake_path())")
cmake_minimum_required(VERSION 3.16)
project(sparc_ov_kernels LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
# The library is built on the machine that runs it (its cache folder is keyed by the CPU's flags).
option(SPARC_NATIVE_ARCH "compile for this CPU (-march=native)" ON)

find_package(OpenVINO REQUIRED COMPONENTS Runtime ONNX)

add_library(sparc_ov_kernels MODULE extension.cpp grouped_bag_sum.cpp bilinear_bag_sum.cpp neighbour_attention.cpp
  knn.cpp column_topk.cpp)
target_link_libraries(sparc_ov_kernels PRIVATE openvino::runtime openvino::frontend::onnx)
target_compile_options(sparc_ov_kernels PRIVATE -O3 -Wall -Wextra)
# KNN rounds its distances as the reference does (knn.cpp: sq_norm): no fused multiply-adds but its own
set_source_files_properties(knn.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
if(SPARC_NATIVE_ARCH)
  target_compile_options(sparc_ov_kernels PRIVATE -march=native)
endif()
