"""sparc-bench end to end on a reduced tiny config: outputs, schema, process isolation, interleaving,
and --device cuda without a GPU. Behaviour only; no test looks at a speed."""

from __future__ import annotations

import math
import os

import pytest

from sparc.benchmarks.schema import check_schema

from .conftest import OPENVINO, bench


def _ok(bench_run) -> dict:
    proc = bench_run["proc"]
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return bench_run["doc"]


def test_benchmark_runs_end_to_end_and_writes_json_markdown_and_png(bench_run):
    _ok(bench_run)
    out = bench_run["out"]
    assert (out / "results.json").stat().st_size > 0
    assert (out / "breakdown.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "results.md").read_text()
    for section in (
        "## Precision ladder",
        "## Per-stage latency",
        "## Ratios",
        "## The limit",
        "## Scaling",
        "## All statistics",
    ):
        assert section in md


def test_results_json_matches_its_schema(bench_run):
    assert check_schema(_ok(bench_run)) == []


def test_every_configuration_of_the_matrix_has_a_row(bench_run):
    doc = _ok(bench_run)
    labels = sorted(r["label"] for r in doc["rows"])
    want = ["tiny ort fp32 sequential", "tiny ort fp32 pipelined", "tiny torch-eager fp32 sequential"]
    assert labels == sorted(want + (["tiny openvino fp32 sequential"] if OPENVINO else []))
    assert doc["failed"] == []
    assert [c["label"] for c in doc["settings"]["configurations"]] == [r["label"] for r in doc["rows"]]


def test_every_row_measured_every_repeat_after_warmup(bench_run):
    for r in _ok(bench_run)["rows"]:
        assert r["repeats"] == 2
        assert r["frames_measured"] == 2  # (2 frames - 1 warm-up) x 2 repeats
        assert len(r["frame_latency"]["repeat_p50"]) == 2
        assert r["frame_latency"]["noise_min"] <= r["frame_latency"]["p50"] <= r["frame_latency"]["noise_max"]


def test_each_configuration_ran_in_its_own_process_and_ort_workers_never_loaded_torch(bench_run):
    rows = _ok(bench_run)["rows"]
    pids = [r["pid"] for r in rows]
    assert len(set(pids)) == len(pids) and os.getpid() not in pids
    assert [r["torch_loaded"] for r in rows if r["backend"] in ("ort", "openvino")] == [False] * (
        3 if OPENVINO else 2
    )
    assert [r["torch_loaded"] for r in rows if r["backend"] == "torch-eager"] == [True]


def test_repeats_are_interleaved_across_configurations(bench_run):
    rows = _ok(bench_run)["rows"]
    windows = sorted((w[0], w[1], r["label"], i) for r in rows for i, w in enumerate(r["repeat_windows"]))
    assert [i for *_, i in windows] == [0] * len(rows) + [1] * len(
        rows
    )  # every first repeat before any second
    assert all(a[1] <= b[0] for a, b in zip(windows, windows[1:]))  # one configuration at a time


def test_every_engine_has_a_matmul_and_a_conv_peak(bench_run):
    peaks = _ok(bench_run)["peaks"]
    cpu = {(p["engine"], p["precision"]) for p in peaks if p["engine"] != "torch"}
    assert cpu and {(p["engine"], p["precision"], p["op"]) for p in peaks if p["engine"] != "torch"} == {
        (e, pr, op) for e, pr in cpu for op in ("MatMul", "Conv")
    }


def test_limit_has_flops_and_fraction_of_peak_for_every_graph(bench_run):
    for r in _ok(bench_run)["rows"]:
        assert set(r["limit"]) == {"camera_backbone", "radar_encoder", "fusion_decoder"}
        for lim in r["limit"].values():
            assert lim["flops"] > 0 and lim["bytes_moved"] > 0
            assert math.isfinite(lim["fraction_of_peak"]) and lim["fraction_of_peak"] > 0


def test_every_graph_and_frame_has_its_floor_and_x_floor(bench_run):
    doc = _ok(bench_run)
    assert doc["bandwidth"]["gbytes_s"] > 0
    for r in doc["rows"]:
        for g, lim in r["limit"].items():
            assert lim["bytes_min"] > 0, g
            assert lim["floor_ms"] == max(lim["compute_floor_ms"], lim["memory_floor_ms"]) > 0
            assert lim["x_floor"] == r["stages"][g]["p50"] / lim["floor_ms"]
        ff = r["frame_floor"]
        assert ff["floor_ms"] == pytest.approx(ff["graphs_floor_ms"] + ff["preprocess_ms"])
        assert math.isfinite(ff["x_floor"]) and ff["x_floor"] > 0
    assert "x floor" in (bench_run["out"] / "results.md").read_text()


def test_every_measured_frame_records_the_radar_slots_its_graphs_ran_at(bench_run):
    for r in _ok(bench_run)["rows"]:
        assert sum(r["radar_slots"].values()) == r["frames_measured"], r["label"]


def test_results_carry_the_cpu_class_of_the_flags(bench_run):
    from sparc.benchmarks.cpu_class import classify

    cpu = _ok(bench_run)["meta"]["machine"]["cpu"]
    assert cpu["class"] == classify(cpu["flags"]).name


def test_ratios_compare_ort_with_torch_and_schedules(bench_run):
    names = {r["name"] for r in _ok(bench_run)["ratios"]}
    assert {"ORT vs torch eager", "best ORT vs best torch", "pipelined vs sequential"} <= names


def test_scaling_sweeps_the_points_axis_with_exponents(bench_run):
    sc = _ok(bench_run)["scaling"]
    assert [row["size"] for row in sc["axes"]["points"]["rows"]] == [256, 1024]
    assert set(sc["axes"]["points"]["exponents"]) == {"radar_encoder", "fusion_decoder"}
    assert math.isfinite(sc["axes"]["points"]["exponents"]["fusion_decoder"]["flops"])


def test_an_axis_given_no_sizes_is_not_swept(bench_run):
    assert list(_ok(bench_run)["scaling"]["axes"]) == ["points"]


def test_metadata_names_machine_versions_commit_and_command(bench_run):
    m = _ok(bench_run)["meta"]
    assert m["command"].startswith("sparc-bench -o ")
    if os.path.exists("/proc/cpuinfo"):
        assert m["machine"]["cpu"]["flags"] and m["machine"]["cpu"]["model"]
    assert len(m["git"]["commit"]) == 40
    assert m["versions"]["onnxruntime"] and m["versions"]["torch"]


def test_device_cuda_without_a_gpu_fails_with_a_clear_message(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    proc = bench(["-o", str(tmp_path), "--device", "cuda", "--backends", "ort", "torch-fp16"], timeout=300)
    assert proc.returncode == 2
    assert "--device cuda" in proc.stderr and "no silent CPU fallback" in proc.stderr
    assert not (tmp_path / "results.json").exists()


def _bench_args(*extra):
    from sparc.benchmarks.cli import build_parser

    return build_parser().parse_args(["--variants", "tiny", *extra])


def test_tiny_at_full_size_defaults_to_the_committed_reference_checkpoint():
    from sparc.benchmarks.inputs import REFERENCE_CHECKPOINTS, reference_checkpoint

    assert reference_checkpoint("tiny", _bench_args()) == REFERENCE_CHECKPOINTS["tiny"]
    assert REFERENCE_CHECKPOINTS["tiny"].is_file()


def test_random_init_reduced_and_overrides_do_not_use_the_reference_checkpoint():
    from sparc.benchmarks.inputs import reference_checkpoint

    for extra in (["--random-init"], ["--reduced"], ["--set", "max_radar_points=1024"]):
        assert reference_checkpoint("tiny", _bench_args(*extra)) is None
    assert reference_checkpoint("small", _bench_args()) is None  # no reference checkpoint for small
