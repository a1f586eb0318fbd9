"""SmoothQuant-style scale migration for MatMuls whose activation input has outlier channels.

A per-tensor INT8 activation scale is set by its largest channel: a few channels 10-100x the others
leave the rest a handful of levels. For X (..., K) @ W (K, N), with a_j = max |X_j| over the
calibration frames and w_j = max_n |W_jn|, s_j = a_j^ALPHA / w_j^(1 - ALPHA) moves range from the
activation to the weight: X' = X / s (a Mul inserted before the MatMul, kept FP32) and W' = diag(s) W,
exactly the same product in real arithmetic; per-channel INT8 weights absorb the larger rows.
Only MatMuls whose input's largest channel exceeds OUTLIER_RATIO times its median channel are migrated.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

ALPHA = 0.5  # migration strength (SmoothQuant's default: half the range to each side)
OUTLIER_RATIO = 10.0  # max channel / median channel of |X| above which a MatMul is migrated
MIN_SCALE = 1e-5  # floor of s (a channel that is zero over every frame keeps s = 1)


def candidates(model: onnx.ModelProto, fixed: dict[str, str]) -> list[onnx.NodeProto]:
    """MatMuls not kept FP32 whose second input is a 2-D float initializer and first is not."""
    inits = {i.name: i for i in model.graph.initializer}
    return [
        n
        for n in model.graph.node
        if n.op_type == "MatMul"
        and n.name not in fixed
        and n.input[0] not in inits
        and n.input[1] in inits
        and inits[n.input[1]].data_type == TensorProto.FLOAT
        and len(inits[n.input[1]].dims) == 2
    ]


def channel_absmax(
    model: onnx.ModelProto, tensors: list[str], feeds: Iterable[dict[str, np.ndarray]]
) -> dict[str, np.ndarray]:
    """{tensor: max |x| per last-axis channel over every frame of `feeds`}, one frame at a time."""
    from sparc.export.fp16 import _session

    probe = onnx.ModelProto()
    probe.CopyFrom(model)
    outputs = {o.name for o in probe.graph.output}
    probe.graph.output.extend(
        helper.make_tensor_value_info(t, TensorProto.FLOAT, None) for t in tensors if t not in outputs
    )
    sess = _session(probe)
    wanted = {i.name for i in sess.get_inputs()}
    out: dict[str, np.ndarray] = {}
    for feed in feeds:
        values = sess.run(tensors, {k: v for k, v in feed.items() if k in wanted})
        for t, v in zip(tensors, values):
            m = np.abs(v.reshape(-1, v.shape[-1])).max(axis=0)  # (K,)
            out[t] = np.maximum(out[t], m) if t in out else m
    return out


def smooth_outliers(
    model: onnx.ModelProto, fixed: dict[str, str], feeds: Callable[[], Iterable[dict[str, np.ndarray]]]
) -> tuple[onnx.ModelProto, list[dict]]:
    """(model with the outlier MatMuls migrated, [{"matmul", "mul", "alpha", "outlier_ratio"}])."""
    nodes = candidates(model, fixed)
    if not nodes:
        return model, []
    stats = channel_absmax(model, sorted({n.input[0] for n in nodes}), feeds())
    out = onnx.ModelProto()
    out.CopyFrom(model)
    inits = {i.name: i for i in out.graph.initializer}
    by_name = {n.name: n for n in out.graph.node}
    records = []
    for node in nodes:
        a = stats[node.input[0]]
        ratio = float(a.max() / max(float(np.median(a)), 1e-12))
        if ratio <= OUTLIER_RATIO:
            continue
        records.append(_migrate(out, by_name[node.name], inits[node.input[1]], a, ratio))
    return (_ordered(out, records), records) if records else (model, [])


def _migrate(model: onnx.ModelProto, node, weight, a: np.ndarray, ratio: float) -> dict:
    """Inserts X * (1/s) before `node` and scales its weight rows by s (a fresh initializer)."""
    w = numpy_helper.to_array(weight)  # (K, N)
    wmax = np.abs(w).max(axis=1)  # (K,)
    s = np.where((a > 0) & (wmax > 0), a**ALPHA / np.maximum(wmax, 1e-12) ** (1 - ALPHA), 1.0)
    s = np.maximum(s, MIN_SCALE).astype(np.float32)  # (K,)
    inv = f"{node.name}__smooth_inv"
    model.graph.initializer.append(numpy_helper.from_array((1.0 / s).astype(np.float32), inv))
    scaled = f"{node.name}__smooth_weight"
    model.graph.initializer.append(numpy_helper.from_array((w * s[:, None]).astype(np.float32), scaled))
    x = f"{node.input[0]}__smooth_{node.name}"
    mul = helper.make_node("Mul", [node.input[0], inv], [x], name=f"{node.name}__smooth")
    node.input[0], node.input[1] = x, scaled
    return {
        "matmul": node.name,
        "mul": mul.name,
        "alpha": ALPHA,
        "outlier_ratio": round(ratio, 1),
        "_node": mul,
    }


def _ordered(model: onnx.ModelProto, records: list[dict]) -> onnx.ModelProto:
    """Places each inserted Mul right before its MatMul (the node list stays topologically sorted)."""
    muls = {r["matmul"]: r.pop("_node") for r in records}
    nodes = []
    for n in model.graph.node:
        if n.name in muls:
            nodes.append(muls[n.name])
        nodes.append(n)
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    return model
