"""The warm-up (`backends/warmup.py`): its timing cache, when it re-times `best`'s candidates, and `auto`
deciding from its times; on the small test export with planted records and planted cached times, so the
choices are known whatever this machine's speed."""

from __future__ import annotations

import json
import os
import time

import pytest

from sparc.runtime.engine.backends import make_backend
from sparc.runtime.engine.backends.autoschedule import auto_schedule
from sparc.runtime.engine.backends.choice import OPENVINO, ORT, WARMUP
from sparc.runtime.engine.backends.openvino_check import cpu_id
from sparc.runtime.engine.backends.warmup import (
    TimingCache,
    Warmup,
    bucket_feeds,
    open_runner,
    time_calls,
)
from sparc.runtime.engine.manifest import Manifest
from sparc.runtime.engine.options import ExecutionOptions
from sparc.runtime.engine.schedules import Schedule
from sparc.spec import GRAPH_NAMES

CAM, RAD, DEC = GRAPH_NAMES


def _rec(passed, ms):
    return {"passed": passed, "ms": ms, "worst": "x: y"}


def test_the_timing_cache_keeps_a_time_across_instances(tmp_path):
    TimingCache(tmp_path / "t.json").put("k", 12.5)
    assert TimingCache(tmp_path / "t.json").get("k") == 12.5


def test_each_configuration_runs_once_untimed_then_once_per_round():
    calls = []
    times = time_calls({"a": calls.append, "b": calls.append}, {"a": "a", "b": "b"}, rounds=3)
    assert calls == ["a", "b"] + ["a", "b"] * 3 and set(times) == {"a", "b"}


def test_a_configurations_time_is_its_fastest_round():
    durations = iter([0.0, 0.03, 0.01, 0.02])  # the untimed run, then three rounds
    times = time_calls({"a": lambda _: time.sleep(next(durations))}, {"a": None}, rounds=3)
    assert 5 <= times["a"] < 20


def _planted(tiny_export, tmp_path, records=None, cpu=None, check=True):
    """A copy of the export (graph files linked) with these backend records and export CPU."""
    out = tmp_path / "export"
    out.mkdir()
    os.symlink(tiny_export / "fp32", out / "fp32")
    data = json.loads((tiny_export / "manifest.json").read_text())
    if check:
        os.symlink(tiny_export / "check", out / "check")
    else:
        del data["check_data"]
    if records is not None:
        data["backend_validation"] = records
    data["export_cpu"] = cpu or cpu_id()
    (out / "manifest.json").write_text(json.dumps(data))
    return Manifest.load(out)


# Two passing configurations per graph, ORT's faster for the camera and the decoder, OpenVINO's for the radar.
PLANTED = {
    ORT: {CAM: {"fp32": _rec(True, 10.0)}, RAD: {"fp32": _rec(True, 9.0)}, DEC: {"fp32": _rec(True, 20.0)}},
    OPENVINO: {
        CAM: {"fp32": _rec(True, 30.0)},
        RAD: {"fp32": _rec(True, 3.0)},
        DEC: {"fp32": _rec(True, 50.0)},
    },
}


@pytest.mark.usefixtures("export_times")
def test_best_runs_each_graph_in_the_faster_planted_configuration(tiny_export, tmp_path):
    pytest.importorskip("openvino", reason="the openvino extra is not installed")
    be = make_backend("openvino", _planted(tiny_export, tmp_path, PLANTED), "best")
    got = {g: (s["runner"], s["precision"]) for g, s in be.describe()["graphs"].items()}
    assert got == {CAM: (ORT, "fp32"), RAD: (OPENVINO, "fp32"), DEC: (ORT, "fp32")}
    graphs, ops = "camera_backbone=ort/fp32 radar_encoder=openvino/fp32 fusion_decoder=ort/fp32", " KNN="
    assert be.label().startswith(graphs + ops)  # the radar encoder's KNN ran in OpenVINO: its form named


@pytest.mark.parametrize("cpu", [None, "Another CPU [isa 000000000000]"], ids=["export's cpu", "another"])
def test_best_follows_the_times_measured_on_this_cpu_not_the_exports(
    tiny_export, tmp_path, timing_cache, cpu
):
    pytest.importorskip("openvino", reason="the openvino extra is not installed")
    m = _planted(tiny_export, tmp_path, PLANTED, cpu=cpu)
    warm, cache = Warmup(m), TimingCache(timing_cache)
    for g in GRAPH_NAMES:  # this CPU: OpenVINO faster for the camera, ORT for the radar
        cache.put(warm.key(g, ORT, "fp32", 2), 50.0 if g == CAM else 5.0)
        cache.put(warm.key(g, OPENVINO, "fp32", 2), 5.0 if g == CAM else 50.0)
    plan = make_backend("openvino", m, "best", budget=_budget(2)).describe()["graphs"]
    assert (plan[CAM]["runner"], plan[RAD]["runner"]) == (OPENVINO, ORT)
    assert {c["measured"] for c in plan[CAM]["candidates"]} == {WARMUP}


def test_the_warm_up_times_the_radar_bucket_the_check_frame_runs_in(tiny_export, tmp_path, timing_cache):
    m = _planted(tiny_export, tmp_path)
    warm = Warmup(m, TimingCache(timing_cache), runs=1)
    assert m.radar_buckets("fp32") == (768,)  # the check frame holds ~600 points: the 768-slot graphs
    assert {warm.slots(g, ORT, "fp32") for g in (RAD, DEC)} == {768}
    assert warm.slots(CAM, ORT, "fp32") is None
    assert "768 radar slots" in warm.key(DEC, ORT, "fp32", 1)
    assert warm.ms(DEC, ORT, "fp32", 1) > 0  # the bucket graph's feed check takes the cut feeds


def test_bucket_feeds_give_the_full_size_graphs_radar_features(tiny_export, tmp_path):
    import numpy as np

    from sparc.runtime.engine.backends.openvino_check import load_check_frame

    m = _planted(tiny_export, tmp_path)
    feeds, _ = load_check_frame(m.check_data(RAD)[0])
    n = int(feeds["radar_valid"].sum())
    full = open_runner(m, RAD, ORT, "fp32", 1).run(feeds)["radar_feats"]
    cut = open_runner(m, RAD, ORT, "fp32", 1, points=768).run(bucket_feeds(m, RAD, feeds, "fp32", 768))
    np.testing.assert_allclose(cut["radar_feats"][:n], full[:n], atol=1e-4)


def _budget(n):
    from sparc.runtime.engine.execution import ThreadBudget

    return ThreadBudget(dict.fromkeys(GRAPH_NAMES, n))


def _plant_scaling(m, timing_cache, times):
    """Cached ORT fp32 times {graph: (ms at 1 thread, ms at 2)} for the warm-up to find."""
    warm, cache = Warmup(m), TimingCache(timing_cache)
    for g, (one, two) in times.items():
        cache.put(warm.key(g, ORT, "fp32", 1), one)
        cache.put(warm.key(g, ORT, "fp32", 2), two)


def test_auto_runs_concurrent_where_the_planted_graphs_do_not_scale(tiny_export, tmp_path, timing_cache):
    m = _planted(tiny_export, tmp_path)
    _plant_scaling(m, timing_cache, {CAM: (60.0, 59.0), RAD: (50.0, 49.0), DEC: (30.0, 29.0)})
    choice = auto_schedule(m, ExecutionOptions(), ["CPUExecutionProvider"], cores=2)
    assert choice.schedule == Schedule.CONCURRENT and choice.intra == {CAM: 1, RAD: 1, DEC: 2}
    assert "concurrent (camera=1, radar=1) 89.0 ms" in choice.reason


def test_auto_for_throughput_pipelines_the_same_graphs(tiny_export, tmp_path, timing_cache):
    m = _planted(tiny_export, tmp_path)
    _plant_scaling(m, timing_cache, {CAM: (60.0, 59.0), RAD: (50.0, 49.0), DEC: (30.0, 29.0)})
    options = ExecutionOptions(objective="throughput")
    assert auto_schedule(m, options, ["CPUExecutionProvider"], cores=2).schedule == Schedule.PIPELINED


def test_auto_without_check_frames_is_the_default_and_says_why(tiny_export, tmp_path):
    choice = auto_schedule(
        _planted(tiny_export, tmp_path, check=False), ExecutionOptions(), ["CPUExecutionProvider"]
    )
    assert not choice.estimates and "no check frames" in choice.reason


def test_the_detector_reports_the_measured_schedule_and_why(tiny_export):
    from sparc.runtime.engine.detector import Detector

    with Detector.from_export(tiny_export, providers=("cpu",)) as det:
        d = det.describe()["schedule_choice"]
    assert d["schedule"] == det.schedule.value and set(d["scaling"]) == set(GRAPH_NAMES)
    assert d["reason"].startswith(det.schedule.value)
