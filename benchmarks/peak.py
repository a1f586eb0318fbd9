"""The machine's measured matrix-multiply peak, the denominator of every stage's fraction of peak.

`ort_matmul_peak` times one square MatMul graph in ONNX Runtime (the backend the runtime uses),
`openvino_matmul_peak` the same graph compiled by OpenVINO (f32, the bf16 inference-precision hint: AMX
on CPUs that have it) and `torch_matmul_peak` the same product in torch; all report the best of several
repeats in GFLOP/s. FP16 on ORT's CPU provider runs through casts to FP32, which this measures rather
than assumes. "int8" is the MatMul between QuantizeLinear/DequantizeLinear pairs (static QDQ, uint8
activations, int8 weights: what the export's INT8 graphs hold), which both engines run as integer
matrix products.
"""

from __future__ import annotations

import time

import numpy as np
import onnx
import onnx.numpy_helper
from onnx import TensorProto, helper

TORCH_DTYPES = {"fp32": "float32", "bf16": "bfloat16", "fp16": "float16"}  # torch dtype of a precision
_ONNX_DTYPES = {"fp32": (TensorProto.FLOAT, np.float32), "fp16": (TensorProto.FLOAT16, np.float16)}


def _best_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def matmul_model(n: int, precision: str) -> onnx.ModelProto:
    """c = a @ b for n x n inputs: fp32 / fp16 tensors, or "int8": a QDQ MatMul with b as a weight."""
    if precision != "int8":
        elem = _ONNX_DTYPES[precision][0]
        nodes = [helper.make_node("MatMul", ["a", "b"], ["c"])]
        inputs = [helper.make_tensor_value_info(x, elem, [n, n]) for x in ("a", "b")]
        graph = helper.make_graph(nodes, "matmul", inputs, [helper.make_tensor_value_info("c", elem, [n, n])])
        return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    rng = np.random.default_rng(1)
    w = onnx.numpy_helper.from_array(rng.standard_normal((n, n)).astype(np.float32), "w")
    consts = [
        onnx.numpy_helper.from_array(np.array(v, dt), name)
        for name, v, dt in (("s", 0.05, np.float32), ("za", 128, np.uint8), ("zw", 0, np.int8))
    ]
    nodes = [
        helper.make_node("QuantizeLinear", ["a", "s", "za"], ["qa"]),
        helper.make_node("DequantizeLinear", ["qa", "s", "za"], ["da"]),
        helper.make_node("QuantizeLinear", ["w", "s", "zw"], ["qw"]),
        helper.make_node("DequantizeLinear", ["qw", "s", "zw"], ["dw"]),
        helper.make_node("MatMul", ["da", "dw"], ["c"]),
    ]
    graph = helper.make_graph(
        nodes,
        "matmul_qdq",
        [helper.make_tensor_value_info("a", TensorProto.FLOAT, [n, n])],
        [helper.make_tensor_value_info("c", TensorProto.FLOAT, [n, n])],
        initializer=[w, *consts],
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])


def _feeds(model: onnx.ModelProto, n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    dtype = {TensorProto.FLOAT: np.float32, TensorProto.FLOAT16: np.float16}
    return {
        i.name: rng.standard_normal((n, n)).astype(dtype[i.type.tensor_type.elem_type])
        for i in model.graph.input
    }


def ort_matmul_peak(n: int = 1024, precision: str = "fp32", threads: int = 2, repeats: int = 10) -> float:
    """GFLOP/s of an n x n x n MatMul on ONNX Runtime's CPU provider (a session from the runtime's factory)."""
    from sparc.runtime.engine.backends.ort_sessions import create_session

    model = matmul_model(n, precision)
    sess = create_session(model, intra_op_threads=threads, inter_op_threads=1)
    feeds = _feeds(model, n)
    sec = _best_seconds(lambda: sess.run(None, feeds), repeats)
    return 2 * n**3 / sec / 1e9


def openvino_matmul_peak(
    n: int = 1024, precision: str = "fp32", threads: int = 2, repeats: int = 10
) -> float:
    """GFLOP/s of an n x n x n MatMul compiled by OpenVINO for the CPU as the runtime compiles its graphs
    (`runtime.openvino.compile_config`: fp32 = f32, bf16 = the bf16 hint, int8 = the QDQ graph)."""
    from sparc.runtime.engine.backends.openvino_graph import compile_config, import_openvino

    ov = import_openvino()
    model = matmul_model(n, "fp32" if precision == "bf16" else precision)
    core = ov.Core()
    compiled = core.compile_model(
        core.read_model(model.SerializeToString()), "CPU", compile_config(precision, threads)
    )
    request, feeds = compiled.create_infer_request(), _feeds(model, n)
    sec = _best_seconds(lambda: request.infer(feeds), repeats)
    return 2 * n**3 / sec / 1e9


def engines_of(describe: dict) -> list[tuple[str, str]]:
    """(engine, precision) pairs a runtime backend's describe() says its graphs run in (ort / openvino)."""
    if "graphs" in describe:  # OpenVINO: a plan per graph; failed graphs run in ONNX Runtime fp32
        return [
            ("openvino" if s["runner"] == "openvino" else "onnxruntime", s["precision"])
            for s in describe["graphs"].values()
        ]
    return [("onnxruntime", describe["precision"])]


def torch_matmul_peak(
    n: int = 1024, dtype: str = "float32", threads: int = 2, repeats: int = 10, device: str = "cpu"
) -> float:
    """GFLOP/s of an n x n x n torch.matmul (dtype float32, bfloat16 or float16) on the CPU or CUDA."""
    import torch

    torch.set_num_threads(threads)
    dt = getattr(torch, dtype)
    a, b = torch.randn(n, n, dtype=dt, device=device), torch.randn(n, n, dtype=dt, device=device)

    def step():
        torch.matmul(a, b)
        if device != "cpu":
            torch.cuda.synchronize()

    sec = _best_seconds(step, repeats)
    return 2 * n**3 / sec / 1e9


def best_peak(fn, sizes: tuple[int, ...] = (1024, 2048), **kwargs) -> dict:
    """The best GFLOP/s of `fn(n=..., **kwargs)` over matrix sizes: {"gflops", "n", "by_size"}."""
    by_size = {n: fn(n=n, **kwargs) for n in sizes}
    n = max(by_size, key=by_size.get)
    return {"gflops": by_size[n], "n": n, "by_size": {str(k): v for k, v in by_size.items()}}


if __name__ == "__main__":
    for p in ("fp32", "fp16", "int8"):
        print(f"ORT MatMul {p}: {ort_matmul_peak(precision=p):.1f} GFLOP/s")
