"""The machine's measured matrix-multiply peak, the denominator of every stage's fraction of peak.

`ort_matmul_peak` times one square MatMul graph in ONNX Runtime (the backend the runtime uses) and
`torch_matmul_peak` the same product in torch; both report the best of several repeats in GFLOP/s. FP16 on
ORT's CPU provider runs through casts to FP32, which this measures rather than assumes.
"""

from __future__ import annotations

import time

import numpy as np
import onnx
from onnx import TensorProto, helper

_ONNX_DTYPES = {"fp32": (TensorProto.FLOAT, np.float32), "fp16": (TensorProto.FLOAT16, np.float16)}


def _best_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def ort_matmul_peak(n: int = 1024, precision: str = "fp32", threads: int = 2, repeats: int = 10) -> float:
    """GFLOP/s of an n x n x n MatMul on ONNX Runtime's CPU provider (a session from the runtime's factory)."""
    from sparc.runtime.kernels import create_session

    elem, np_dtype = _ONNX_DTYPES[precision]
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["a", "b"], ["c"])],
        "matmul",
        [helper.make_tensor_value_info("a", elem, [n, n]), helper.make_tensor_value_info("b", elem, [n, n])],
        [helper.make_tensor_value_info("c", elem, [n, n])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    sess = create_session(model, intra_op_threads=threads, inter_op_threads=1)
    rng = np.random.default_rng(0)
    feeds = {
        "a": rng.standard_normal((n, n)).astype(np_dtype),
        "b": rng.standard_normal((n, n)).astype(np_dtype),
    }
    sec = _best_seconds(lambda: sess.run(None, feeds), repeats)
    return 2 * n**3 / sec / 1e9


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


def onnx_dtype_name(model: onnx.ModelProto) -> str:
    return (
        "fp16"
        if any(i.type.tensor_type.elem_type == TensorProto.FLOAT16 for i in model.graph.input)
        else "fp32"
    )


if __name__ == "__main__":
    for p in ("fp32", "fp16"):
        print(f"ORT MatMul {p}: {ort_matmul_peak(precision=p):.1f} GFLOP/s")
