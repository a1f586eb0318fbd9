"""`--backend ort --precision best`: per graph the fastest precision that passed the export's ONNX
Runtime validation (its recorded timings), fp32 unless another is clearly faster; radar buckets of the
precisions the bucket graphs run in; fp32 when nothing was timed or on another provider."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sparc.runtime.engine.backends import make_backend
from sparc.runtime.engine.backends.base import BEST_MARGIN, fastest_passed
from sparc.runtime.engine.backends.ort import ORT_KEY, ort_plan
from sparc.runtime.engine.manifest import Manifest
from sparc.synth.frames import synthetic_frames

# `best` from the planted records' times (conftest.py: export_times)
pytestmark = pytest.mark.usefixtures("export_times")


def _rec(passed, ms):
    return {"passed": passed, "ms": ms, "worst": "x: y"}


def test_fastest_passed_takes_a_clearly_faster_precision():
    assert fastest_passed({"fp32": _rec(True, 470.0), "int8": _rec(True, 290.0)}) == "int8"


def test_fastest_passed_keeps_fp32_within_the_margin():
    near = 100.0 * (1.0 - BEST_MARGIN / 2)
    assert fastest_passed({"fp32": _rec(True, 100.0), "int8": _rec(True, near)}) == "fp32"


def test_fastest_passed_ignores_a_failed_or_disallowed_precision():
    recs = {"fp32": _rec(True, 400.0), "int8": _rec(False, 100.0), "fp16": _rec(True, 150.0)}
    assert fastest_passed(recs) == "fp16"
    assert fastest_passed(recs, allowed=("fp32", "int8")) == "fp32"
    assert fastest_passed({"fp32": _rec(False, 1.0)}) is None


def _with_int8(tiny_export, tmp_path, records, int8_buckets=False, unquantised=()):
    """A copy of the export's manifest with an "int8" precision that reads the fp32 graph files (its
    radar buckets dropped unless int8_buckets, as the INT8 export writes none) and these ORT records;
    the graphs in `unquantised` have INT8 decisions that chose nothing."""
    data = json.loads((tiny_export / "manifest.json").read_text())
    data["validation"]["int8_decisions"] = {g: [{"group": "chosen", "op_types": []}] for g in unquantised}
    int8 = json.loads(json.dumps(data["precisions"]["fp32"]))
    if not int8_buckets:
        int8.pop("radar_buckets", None)
    data["precisions"]["int8"] = int8
    data["backend_validation"] = {ORT_KEY: records}
    out = tmp_path / "export"
    out.mkdir()
    (out / "fp32").symlink_to(tiny_export / "fp32")
    (out / "manifest.json").write_text(json.dumps(data))
    return Manifest.load(out)


CAMERA_INT8 = {
    "camera_backbone": {"fp32": _rec(True, 470.0), "int8": _rec(True, 290.0)},
    "radar_encoder": {"fp32": _rec(True, 11.9), "int8": _rec(True, 11.4)},  # within the noise
    "fusion_decoder": {"fp32": _rec(True, 420.0), "int8": _rec(True, 425.0)},
}


def test_best_runs_each_graph_in_its_fastest_passed_precision(tiny_export, tmp_path):
    be = make_backend("ort", _with_int8(tiny_export, tmp_path, CAMERA_INT8), "best", providers=["cpu"])
    got = {g: s["precision"] for g, s in be.describe()["graphs"].items()}
    assert got == {"camera_backbone": "int8", "radar_encoder": "fp32", "fusion_decoder": "fp32"}
    assert {g: s.precision for g, s in be.sessions.items()} == got
    assert "camera_backbone=ort/int8" in be.label()


def test_best_keeps_the_radar_buckets_when_the_bucket_graphs_run_fp32(tiny_export, tmp_path):
    be = make_backend("ort", _with_int8(tiny_export, tmp_path, CAMERA_INT8), "best", providers=["cpu"])
    assert be.radar_buckets == Manifest.load(tiny_export).radar_buckets("fp32") != ()


FASTER_DECODER = {**CAMERA_INT8, "fusion_decoder": {"fp32": _rec(True, 420.0), "int8": _rec(True, 200.0)}}


def test_best_keeps_a_bucket_graph_in_a_precision_with_the_buckets(tiny_export, tmp_path):
    """The full-size timing cannot show what the buckets save: int8 without buckets is not a candidate."""
    be = make_backend("ort", _with_int8(tiny_export, tmp_path, FASTER_DECODER), "best", providers=["cpu"])
    assert be.plan["fusion_decoder"]["precision"] == "fp32"
    assert be.radar_buckets != ()


def test_best_picks_a_bucket_graph_precision_that_has_the_buckets(tiny_export, tmp_path):
    m = _with_int8(tiny_export, tmp_path, FASTER_DECODER, int8_buckets=True)
    be = make_backend("ort", m, "best", providers=["cpu"])
    assert be.plan["fusion_decoder"]["precision"] == "int8"
    assert be.radar_buckets == m.radar_buckets("fp32")


def test_best_never_picks_an_int8_slot_that_quantised_nothing(tiny_export, tmp_path):
    m = _with_int8(tiny_export, tmp_path, CAMERA_INT8, unquantised=("camera_backbone",))
    assert ort_plan(m, "best", ["CPUExecutionProvider"])["camera_backbone"]["precision"] == "fp32"


def test_best_mixed_precisions_hand_features_on_unchanged(tiny_export, tmp_path):
    """The plan's graphs chain like one precision's: the decoder takes the int8-slot camera features."""
    m = _with_int8(tiny_export, tmp_path, CAMERA_INT8)
    best, fp32 = make_backend("ort", m, "best", providers=["cpu"]), make_backend("ort", m, "fp32")
    frame = synthetic_frames(m.config, num_frames=1, seed=3)[0]
    feats = best.run("camera_backbone", frame)
    np.testing.assert_array_equal(feats["img_feats_s16"], fp32.run("camera_backbone", frame)["img_feats_s16"])


def test_best_without_ort_records_is_fp32(tiny_export, tmp_path):
    plan = ort_plan(_with_int8(tiny_export, tmp_path, {}), "best", ["CPUExecutionProvider"])
    assert {s["precision"] for s in plan.values()} == {"fp32"}
    assert all("no ONNX Runtime timings" in s["reason"] for s in plan.values())


def test_best_on_another_provider_is_fp32_and_says_why(tiny_export, tmp_path):
    m = _with_int8(tiny_export, tmp_path, CAMERA_INT8)
    plan = ort_plan(m, "best", ["CUDAExecutionProvider", "CPUExecutionProvider"])
    assert {s["precision"] for s in plan.values()} == {"fp32"}
    assert "CUDAExecutionProvider" in plan["camera_backbone"]["reason"]


def test_an_explicit_precision_runs_every_graph(tiny_export, tmp_path):
    plan = ort_plan(_with_int8(tiny_export, tmp_path, CAMERA_INT8), "int8", ["CPUExecutionProvider"])
    assert {s["precision"] for s in plan.values()} == {"int8"}


def test_the_export_records_ort_timings_of_every_graph(tiny_export):
    records = Manifest.load(tiny_export).backend_validation(ORT_KEY)
    for g in ("camera_backbone", "radar_encoder", "fusion_decoder"):
        assert records[g]["fp32"]["passed"] and records[g]["fp32"]["ms"] > 0, records.get(g)
