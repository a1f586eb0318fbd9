"""Where OpenVINO's bf16 runs in a graph: everywhere (the bf16 hint) or only in its weight GEMMs.

Under the bf16 hint the CPU plugin runs every node it can in bf16 (8 mantissa bits). That holds for the
camera backbone's convolutions, but not where a graph computes geometry: the radar encoder's kNN
distances and the decoder's image projections, range bias, softmax logits, top-k scores and box
decoding. Measured on the AVX-512 EPYC with the whole-graph hint: the radar features up to 1.98 off,
the decoder's top-k rows 42% agreeing. For the graphs in WEIGHT_GEMMS_ONLY, bf16 is written into the
model instead (`weight_gemms_in_bf16`): every MatMul with a constant weight of at least MIN_WEIGHT
values reads its input and weight converted to bf16 and returns f32, and the graph compiles at the f32
hint, so the plugin runs exactly those GEMMs in bf16 (accumulating in f32) and every other node in
f32. OpenVINO's own mark for this (rt_info `precise_0`, disable_fp16_compression) kept no node in f32
under the bf16 hint in OpenVINO 2026.5.1, so it is not used.
"""

from __future__ import annotations

import numpy as np

# graphs whose "bf16" is their weight GEMMs in bf16, the rest f32; other graphs take the bf16 hint
WEIGHT_GEMMS_ONLY = ("radar_encoder", "fusion_decoder")
# smallest weight (values) a bf16 GEMM gets: smaller ones (e.g. a 3 -> 64 point embedding) are a
# rounding risk on raw coordinates for no measurable time
MIN_WEIGHT = 4096


def weight_gemms_only(graph: str, precision: str) -> bool:
    """Whether `graph` at OpenVINO `precision` runs bf16 in its weight GEMMs only (f32 hint)."""
    return precision == "bf16" and graph in WEIGHT_GEMMS_ONLY


def _constant_weight(value) -> bool:
    node = value.get_node()
    return (
        node.get_type_name() == "Constant"
        and value.get_element_type().get_type_name() == "f32"
        and int(np.prod(list(value.get_shape()))) >= MIN_WEIGHT
    )


def weight_gemms_in_bf16(model) -> int:
    """Rewrites `model` in place: each MatMul whose second input is a constant f32 weight of at least
    MIN_WEIGHT values computes Convert(bf16) inputs and returns Convert(f32). Returns how many."""
    import openvino.opset13 as ops

    count = 0
    for op in list(model.get_ordered_ops()):
        if op.get_type_name() != "MatMul" or not _constant_weight(op.input_value(1)):
            continue
        attrs = op.get_attributes()
        a, w = (ops.convert(op.input_value(i), "bf16") for i in (0, 1))
        gemm = ops.matmul(a, w, attrs["transpose_a"], attrs["transpose_b"])
        out = ops.convert(gemm, "f32")
        gemm.set_friendly_name(op.get_friendly_name())
        names = op.output(0).get_names()
        op.output(0).replace(out.output(0))
        if names:  # a graph output: the tensor names move to the f32 value that replaces it
            op.output(0).get_tensor().set_names(set())
            out.output(0).get_tensor().set_names(names)
        count += 1
    model.validate_nodes_and_infer_types()
    return count
