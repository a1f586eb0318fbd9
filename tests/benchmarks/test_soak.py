"""The soak benchmark (benchmarks/soak.py): its bounds on synthetic numbers, and one tiny end-to-end run."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from sparc.benchmarks.soak import EXIT_BOUND, EXIT_OK, SoakBounds, SoakError, SoakSamples, assess, main

BOUNDS = SoakBounds(settle=2, window=4)


def _samples(rss=None, latency=None, fds=(10, 12, 12)) -> SoakSamples:
    n = 12
    return SoakSamples(rss or [100.0] * n, latency or [10.0] * n, [5.0] * n, *fds)


def test_rss_growth_is_the_last_frame_over_the_settle_frame():
    rss = [50.0, 80.0] + [100.0] * 9 + [106.0]  # the load before frame 2 does not count
    v = assess(_samples(rss=rss), BOUNDS)["rss"]
    assert (v["at_settle_mb"], v["end_mb"], v["growth"], v["verdict"]) == (100.0, 106.0, 0.06, "FAIL")
    assert assess(_samples(rss=rss[:-1] + [104.0]), BOUNDS)["rss"]["verdict"] == "pass"


def test_latency_drift_is_the_last_window_p50_over_the_early_window_p50():
    latency = [99.0, 99.0] + [10.0, 10.0, 30.0, 10.0] + [10.0, 10.0] + [12.0, 12.0, 1.0, 12.0]
    v = assess(_samples(latency=latency), BOUNDS)["latency"]
    assert v["early_window"] == [2, 6] and v["late_window"] == [8, 12]
    assert (v["early_p50_ms"], v["late_p50_ms"], v["drift"], v["verdict"]) == (10.0, 12.0, 0.2, "FAIL")


def test_descriptors_left_open_after_the_settle_frame_fail():
    assert assess(_samples(fds=(10, 12, 13)), BOUNDS)["fds"]["verdict"] == "FAIL"
    assert assess(_samples(fds=(10, 12, 11)), BOUNDS)["fds"]["verdict"] == "pass"
    assert assess(_samples(fds=(None, None, None)), BOUNDS)["fds"]["verdict"] == "n/a"


def test_too_few_frames_for_the_windows_is_a_soak_error():
    with pytest.raises(SoakError, match="at least 6 frames"):
        assess(SoakSamples([1.0] * 5, [1.0] * 5, [1.0] * 5, 1, 1, 1), BOUNDS)


def _dummy_export(out: Path) -> Path:
    path = Path(__file__).parents[1] / "runtime" / "dummy.py"
    spec = importlib.util.spec_from_file_location("sparc_soak_test_dummy", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.write_dummy_export(out)


def test_tiny_soak_writes_every_frame_and_a_verdict_per_bound(tmp_path):
    from sparc.synth import make_recording

    make_recording(tmp_path / "rec", scenes=1, frames=3, seed=0)
    export = _dummy_export(tmp_path / "export")
    out = tmp_path / "soak" / "run.json"
    argv = ["--export", str(export), "--data", str(tmp_path / "rec"), "--frames", "12", "-o", str(out)]
    code = main([*argv, "--settle", "2", "--window", "4", "--schedule", "sequential", "--threads", "1"])
    doc = json.loads(out.read_text())
    verdicts = {k: v["verdict"] for k, v in doc["verdicts"].items()}
    assert code == (EXIT_OK if "FAIL" not in verdicts.values() else EXIT_BOUND)
    assert set(verdicts) == {"rss", "latency", "fds"} and set(verdicts.values()) <= {"pass", "FAIL"}
    assert len(doc["per_frame"]["rss_mb"]) == 12 and min(doc["per_frame"]["rss_mb"]) > 0
    assert (doc["ran"]["passes"], doc["ran"]["samples_written"]) == (4, 3)
    md = out.with_suffix(".md").read_text()
    assert all(row in md for row in ("| RSS growth |", "| latency drift (p50) |", "| open fds |"))
