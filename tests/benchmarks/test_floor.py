"""Each graph's floor (compute or memory bound), x floor, and the frame's floor, on known numbers."""

from __future__ import annotations

import math

import pytest

from sparc.benchmarks.floor import frame_floor, graph_floor, with_floors


def test_compute_bound_graph_floor_is_flops_over_peak():
    f = graph_floor(flops=20 * 10**9, bytes_min=10**8, peak_gflops=200.0, gbytes_s=20.0)
    assert f.compute_ms == pytest.approx(100.0)  # 20 GFLOP at 200 GFLOP/s
    assert f.memory_ms == pytest.approx(5.0)  # 0.1 GB at 20 GB/s
    assert (f.ms, f.bound) == (pytest.approx(100.0), "compute")


def test_memory_bound_graph_floor_is_bytes_over_bandwidth():
    f = graph_floor(flops=10**9, bytes_min=4 * 10**9, peak_gflops=100.0, gbytes_s=20.0)
    assert (f.ms, f.bound) == (pytest.approx(200.0), "memory")


def test_floor_without_a_peak_is_unknown():
    f = graph_floor(flops=10**9, bytes_min=10**9, peak_gflops=math.nan, gbytes_s=20.0)
    assert math.isnan(f.ms) and f.bound == "unknown"


def _stats(p50: float) -> dict:
    return {"p50": p50}


def _row() -> dict:
    graphs = {"camera_backbone": (20e9, 300.0), "radar_encoder": (1e9, 20.0), "fusion_decoder": (10e9, 250.0)}
    return {
        "stages": {
            "read": _stats(4.0),
            "camera_preprocess": _stats(5.0),
            "radar_preprocess": _stats(1.0),
            **{g: _stats(ms) for g, (_, ms) in graphs.items()},
        },
        "limit": {
            g: {"flops": int(fl), "bytes_min": 10**6, "bytes_moved": 2 * 10**9, "peak_gflops": 100.0}
            for g, (fl, _) in graphs.items()
        },
        "frame_latency": _stats(620.0),
        "frame_wall": _stats(310.0),
    }


def test_x_floor_per_graph_is_p50_over_floor():
    lim = with_floors(_row(), gbytes_s=20.0)["limit"]
    assert lim["camera_backbone"]["floor_ms"] == pytest.approx(200.0)
    assert lim["camera_backbone"]["x_floor"] == pytest.approx(1.5)
    assert lim["fusion_decoder"]["x_floor"] == pytest.approx(2.5)
    assert lim["fusion_decoder"]["unfused_memory_ms"] == pytest.approx(100.0)  # 2 GB at 20 GB/s


def test_frame_floor_sums_graph_floors_and_measured_preprocessing():
    ff = frame_floor(with_floors(_row(), gbytes_s=20.0))
    assert ff["graphs_floor_ms"] == pytest.approx(200.0 + 10.0 + 100.0)
    assert ff["preprocess_ms"] == pytest.approx(10.0)
    assert ff["floor_ms"] == pytest.approx(320.0)
    assert ff["x_floor"] == pytest.approx(620.0 / 320.0)
    assert ff["x_floor_wall"] == pytest.approx(310.0 / 320.0)


def test_a_graphs_peak_mixes_in_the_conv_peak_by_its_conv_flops():
    from sparc.benchmarks.matrix import BenchConfig
    from sparc.benchmarks.rows import graph_peaks

    peaks = [
        {"engine": "openvino", "precision": "int8", "device": "cpu", "op": "MatMul", "gflops": 160.0},
        {"engine": "openvino", "precision": "int8", "device": "cpu", "op": "Conv", "gflops": 320.0},
    ]
    costs = {"camera_backbone": {"flops": 100, "conv_flops": 100}, "fusion_decoder": {"flops": 100}}
    c = BenchConfig("tiny", "openvino", "int8", "sequential")
    got = graph_peaks(
        c, {"camera_backbone": "openvino/int8", "fusion_decoder": "openvino/int8"}, peaks, costs
    )
    assert got == {"camera_backbone": 320.0, "fusion_decoder": 160.0}


def test_merged_peaks_keep_the_best_of_each_op_apart():
    from sparc.benchmarks.rows import merge_peaks

    def peak(op, gflops):
        return {"engine": "onnxruntime", "precision": "int8", "device": "cpu", "op": op, "gflops": gflops}

    got = merge_peaks(
        [{**p, "n": 1, "by_size": {}} for p in (peak("MatMul", 1.0), peak("Conv", 3.0), peak("Conv", 2.0))]
    )
    assert sorted((p["op"], p["gflops"]) for p in got) == [("Conv", 3.0), ("MatMul", 1.0)]


def test_openvino_bf16_decoder_peak_mixes_its_weight_gemms_at_bf16_and_the_rest_at_f32():
    from sparc.benchmarks.matrix import BenchConfig
    from sparc.benchmarks.rows import graph_peaks

    def peak(precision, gflops):
        return {
            "engine": "openvino",
            "precision": precision,
            "device": "cpu",
            "op": "MatMul",
            "gflops": gflops,
        }

    peaks = [peak("fp32", 100.0), peak("bf16", 200.0)]
    costs = {"fusion_decoder": {"flops": 100, "weight_gemm_flops": 50}, "camera_backbone": {"flops": 100}}
    c = BenchConfig("tiny", "openvino", "bf16", "sequential")
    got = graph_peaks(
        c, {"camera_backbone": "openvino/bf16", "fusion_decoder": "openvino/bf16"}, peaks, costs
    )
    assert got["fusion_decoder"] == pytest.approx(100 / (50 / 200 + 50 / 100))  # 133: between the two
    assert got["camera_backbone"] == 200.0  # the whole-graph hint: every FLOP at the bf16 peak
