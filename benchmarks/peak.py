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
# (channels, height, width) of the Conv peak: 3x3 layers of tiny's camera at its 256 x 704 input (stride
# 4 at 256 channels, stride 8 at 128 and 256, stride 16 at 512). A Conv runs at another rate than a MatMul
# (AVX2 EPYC, OpenVINO: INT8 Conv 326 GFLOP/s, INT8 MatMul 163), so a graph's Conv FLOPs get this peak
# (`effective_peak`), the best over the shapes: one shape timed 10 times gave an ORT INT8 Conv peak of
# 199 GFLOP/s in one benchmark run and 282 in another on the same quiet machine.
CONV_SHAPES = ((256, 64, 176), (128, 32, 88), (256, 32, 88), (512, 16, 44))
CONV_SHAPE = CONV_SHAPES[0]  # the shape the FLOP counter's test model uses
MIN_SECONDS = 0.5  # each peak is the best of at least `repeats` runs and of at least this long timing


def _best_seconds(fn, repeats: int, min_seconds: float = MIN_SECONDS) -> float:
    """The fastest of `repeats` timed runs after one untimed one, timing on until `min_seconds` have
    passed (a best-of on a shared machine needs enough runs to catch a quiet one)."""
    fn()  # warm-up
    best, spent, runs = float("inf"), 0.0, 0
    while runs < repeats or spent < min_seconds:
        t0 = time.perf_counter()
        fn()
        took = time.perf_counter() - t0
        best, spent, runs = min(best, took), spent + took, runs + 1
    return best


def matmul_model(n: int, precision: str) -> onnx.ModelProto:
    """c = a @ b for n x n inputs: fp32 / fp16 tensors, or "int8": a QDQ MatMul with b as a weight."""
    if precision != "int8":
        elem = _ONNX_DTYPES[precision][0]
        nodes = [helper.make_node("MatMul", ["a", "b"], ["c"])]
        inputs = [helper.make_tensor_value_info(x, elem, [n, n]) for x in ("a", "b")]
        graph = helper.make_graph(nodes, "matmul", inputs, [helper.make_tensor_value_info("c", elem, [n, n])])
        return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    w = np.random.default_rng(1).standard_normal((n, n)).astype(np.float32)
    return _weighted_model("MatMul", {}, [n, n], [n, n], w, "int8")


def conv_model(precision: str, shape: tuple[int, int, int] = CONV_SHAPE) -> onnx.ModelProto:
    """A 3x3 Conv (stride 1, padded) of a (1, C, H, W) fp32 input with C output channels: fp32, or
    "int8": QDQ as the export's INT8 camera holds it."""
    c, h, w = shape
    weight = (np.random.default_rng(1).standard_normal((c, c, 3, 3)) * 0.05).astype(np.float32)
    return _weighted_model("Conv", {"pads": [1, 1, 1, 1]}, [1, c, h, w], [1, c, h, w], weight, precision)


def conv_flops(shape: tuple[int, int, int] = CONV_SHAPE) -> int:
    """FLOPs of one conv_model run (a multiply-add is 2)."""
    c, h, w = shape
    return 2 * c * c * 9 * h * w


def _weighted_model(op: str, attrs: dict, in_shape, out_shape, weight: np.ndarray, precision: str):
    """y = op(x, w) with w an initialiser; "int8": x and w each through a QuantizeLinear /
    DequantizeLinear pair (uint8 activations, int8 weights)."""
    consts = [onnx.numpy_helper.from_array(weight, "w")]
    if precision == "int8":
        consts += [
            onnx.numpy_helper.from_array(np.array(v, dt), name)
            for name, v, dt in (("s", 0.05, np.float32), ("za", 128, np.uint8), ("zw", 0, np.int8))
        ]
        nodes = [
            helper.make_node("QuantizeLinear", ["x", "s", "za"], ["qx"]),
            helper.make_node("DequantizeLinear", ["qx", "s", "za"], ["dx"]),
            helper.make_node("QuantizeLinear", ["w", "s", "zw"], ["qw"]),
            helper.make_node("DequantizeLinear", ["qw", "s", "zw"], ["dw"]),
            helper.make_node(op, ["dx", "dw"], ["yf" if op == "Conv" else "y"], **attrs),
        ]
        if op == "Conv":  # a quantised output, as the export's INT8 Convs have: ORT fuses QLinearConv then
            nodes += [
                helper.make_node("QuantizeLinear", ["yf", "s", "za"], ["qy"]),
                helper.make_node("DequantizeLinear", ["qy", "s", "za"], ["y"]),
            ]
    else:
        nodes = [helper.make_node(op, ["x", "w"], ["y"], **attrs)]
    graph = helper.make_graph(
        nodes,
        f"{op.lower()}_{precision}",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, in_shape)],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, out_shape)],
        initializer=consts,
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])


def _feeds(model: onnx.ModelProto) -> dict[str, np.ndarray]:
    """Random inputs of the model's declared shapes (dtype from the graph)."""
    rng = np.random.default_rng(0)
    dtype = {TensorProto.FLOAT: np.float32, TensorProto.FLOAT16: np.float16}
    out = {}
    for i in model.graph.input:
        shape = [d.dim_value for d in i.type.tensor_type.shape.dim]
        out[i.name] = rng.standard_normal(shape).astype(dtype[i.type.tensor_type.elem_type])
    return out


def ort_matmul_peak(n: int = 1024, precision: str = "fp32", threads: int = 2, repeats: int = 10) -> float:
    """GFLOP/s of an n x n x n MatMul on ONNX Runtime's CPU provider (a session from the runtime's factory)."""
    from sparc.runtime.engine.backends.ort_sessions import create_session

    model = matmul_model(n, precision)
    sess = create_session(model, intra_op_threads=threads, inter_op_threads=1)
    feeds = _feeds(model)
    sec = _best_seconds(lambda: sess.run(None, feeds), repeats)
    return 2 * n**3 / sec / 1e9


def ort_conv_peak(
    precision: str = "fp32", threads: int = 2, repeats: int = 10, shape: tuple[int, int, int] = CONV_SHAPE
) -> float:
    """GFLOP/s of conv_model at `shape` on ONNX Runtime's CPU provider."""
    from sparc.runtime.engine.backends.ort_sessions import create_session

    model = conv_model(precision, shape)
    sess = create_session(model, intra_op_threads=threads, inter_op_threads=1)
    feeds = _feeds(model)
    return conv_flops(shape) / _best_seconds(lambda: sess.run(None, feeds), repeats) / 1e9


def openvino_conv_peak(
    precision: str = "fp32", threads: int = 2, repeats: int = 10, shape: tuple[int, int, int] = CONV_SHAPE
) -> float:
    """GFLOP/s of conv_model at `shape` compiled by OpenVINO as the runtime compiles its graphs."""
    model = conv_model("fp32" if precision == "bf16" else precision, shape)
    request = _openvino_request(model, precision, threads)
    feeds = _feeds(model)
    return conv_flops(shape) / _best_seconds(lambda: request.infer(feeds), repeats) / 1e9


def best_conv_peak(fn, shapes=CONV_SHAPES, **kwargs) -> dict:
    """The best GFLOP/s of `fn(shape=..., **kwargs)` over Conv shapes: {"gflops", "n" (its channels),
    "by_size" ({"CxHxW": GFLOP/s})}."""
    by_shape = {tuple(sh): fn(shape=tuple(sh), **kwargs) for sh in shapes}
    best = max(by_shape, key=by_shape.get)
    return {
        "gflops": by_shape[best],
        "n": best[0],
        "by_size": {"x".join(map(str, sh)): v for sh, v in by_shape.items()},
    }


def effective_peak(matmul: float | None, conv: float | None, flops: int, conv_part: int) -> float | None:
    """The peak of a graph whose FLOPs are `conv_part` Conv and the rest MatMul-like: FLOPs over the
    time each part takes at its own peak (the MatMul peak alone where no Conv peak was measured). Any
    two-part mix reads the same way (rows.graph_peaks: OpenVINO bf16's weight GEMMs as the part)."""
    if not matmul or not flops:
        return matmul
    if not conv or not conv_part:
        return matmul
    return flops / (conv_part / conv + (flops - conv_part) / matmul)


def openvino_matmul_peak(
    n: int = 1024, precision: str = "fp32", threads: int = 2, repeats: int = 10
) -> float:
    """GFLOP/s of an n x n x n MatMul compiled by OpenVINO for the CPU as the runtime compiles its graphs
    (`runtime.openvino.compile_config`: fp32 = f32, bf16 = the bf16 hint, int8 = the QDQ graph)."""
    model = matmul_model(n, "fp32" if precision == "bf16" else precision)
    request, feeds = _openvino_request(model, precision, threads), _feeds(model)
    sec = _best_seconds(lambda: request.infer(feeds), repeats)
    return 2 * n**3 / sec / 1e9


def _openvino_request(model: onnx.ModelProto, precision: str, threads: int):
    """An infer request of `model` compiled for the CPU with the runtime's config of `precision`."""
    from sparc.runtime.engine.backends.openvino_graph import compile_config, import_openvino

    ov = import_openvino()
    core = ov.Core()
    compiled = core.compile_model(
        core.read_model(model.SerializeToString()), "CPU", compile_config(precision, threads)
    )
    return compiled.create_infer_request()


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
