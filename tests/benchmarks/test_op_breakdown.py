"""ORT operator-time breakdown: profiler events summed per operator type, the untimed run left out."""

import numpy as np
import onnx
from onnx import TensorProto, helper

from sparc.benchmarks.op_breakdown import _sum_kernels, format_breakdown, profile_ops


def _model(path):
    w = helper.make_tensor("w", TensorProto.FLOAT, [64, 64], np.ones(64 * 64, np.float32))
    nodes = [helper.make_node("MatMul", ["x", "w"], ["y"]), helper.make_node("Relu", ["y"], ["z"])]
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [32, 64])],
        [helper.make_tensor_value_info("z", TensorProto.FLOAT, [32, 64])],
        initializer=[w],
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    return str(path)


def _event(op, dur):
    return {"cat": "Node", "name": f"{op}_1_kernel_time", "dur": dur, "args": {"op_name": op}}


def test_untimed_first_run_is_left_out_of_the_sums():
    events = [_event("MatMul", 9000), _event("Relu", 9000)] + [
        _event("MatMul", 1000),
        _event("Relu", 500),
    ] * 2
    t = _sum_kernels(events, runs=2)
    assert t.ms == {"MatMul": 1.0, "Relu": 0.5} and t.nodes == {"MatMul": 1, "Relu": 1}


def test_profile_counts_each_node_of_the_graph_once_per_run(tmp_path):
    t = profile_ops(_model(tmp_path / "m.onnx"), {"x": np.ones((32, 64), np.float32)}, runs=3, threads=1)
    assert set(t.nodes) == {"MatMul", "Relu"} and all(n == 1 for n in t.nodes.values())
    assert t.total_ms > 0


def test_report_states_totals_and_their_ratio_first():
    ops = {"fp32": {"MatMul": {"ms": 10.0, "nodes": 1}}, "int8": {"QuantizeLinear": {"ms": 3.0, "nodes": 1}}}
    result = {
        "graph": "g",
        "runs": 2,
        "threads": 1,
        "cpu": {"model": "cpu", "class": "avx2"},
        "precisions": {p: {"total_ms": sum(v["ms"] for v in o.values()), "ops": o} for p, o in ops.items()},
    }
    text = format_breakdown(result)
    assert text.splitlines()[2].startswith("**fp32 10 ms (1.00x), int8 3 ms (0.30x)**")
    assert "Quantise/dequantise: int8 3 ms" in text
