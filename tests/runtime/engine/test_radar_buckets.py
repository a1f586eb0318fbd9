"""Radar shape buckets at run time, on the real tiny export (conftest: max_radar_points 1024, bucket 768):
which graphs a frame runs, that the report says so, and that the detections do not change."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from sparc.export.validate import judged_error, tolerance_for
from sparc.runtime import Detector, open_recording
from sparc.runtime.engine.backends import make_backend
from sparc.runtime.engine.execution import SessionError
from sparc.runtime.engine.manifest import MANIFEST_NAME, Manifest
from sparc.runtime.engine.manifest_write import write_manifest
from sparc.runtime.io.load import load_frame
from sparc.runtime.preprocess.radar import RadarPreprocessor
from sparc.runtime.preprocess.radar_order import radar_indices
from sparc.spec import GRAPH_NAMES, bucket_config, graph_specs, radar_bucket


def _frames(det, recording):
    return open_recording(recording, "v1.0-mini", config=det)  # 2 scenes and the faults scene


@pytest.fixture(scope="module")
def runs(tiny_export, small_recording):
    """{"buckets" | "full": (detections, frame report entries)} of one sequential pass over the recording."""
    out = {}
    for name, buckets in (("buckets", True), ("full", False)):
        with Detector.from_export(tiny_export, schedule="sequential", radar_buckets=buckets) as det:
            dets = list(det.run(_frames(det, small_recording)))
            out[name] = (dets, [s.to_dict() for s in det.statuses])
    return out


def _radar(entry: dict) -> dict:
    return entry["inputs"]["radar"]


def test_the_export_validated_its_radar_bucket(tiny_export):
    m = Manifest.load(tiny_export)
    assert m.radar_buckets("fp32") == (768,)
    assert m.validation["radar_buckets"]["passed"]


def test_a_frame_runs_the_smallest_bucket_that_holds_its_points(tiny_export, runs):
    m = Manifest.load(tiny_export)
    frames = runs["buckets"][1]
    for entry in frames:
        r = _radar(entry)
        assert r["radar_bucket"] == radar_bucket(r["radar_points"], m.radar_buckets("fp32"), 1024)
    assert sum(_radar(e)["radar_bucket"] == 768 for e in frames) >= 6  # ~580-680 points per frame


def test_a_frame_over_the_largest_bucket_runs_the_full_size_graphs(runs):
    crowded = [_radar(e) for e in runs["buckets"][1] if _radar(e)["radar_dropped_limit"]]
    assert crowded and all(r["radar_bucket"] == 1024 for r in crowded)  # the faults scene's radar flood


def test_the_frame_report_names_the_radar_bucket(runs):
    assert all(json.loads(json.dumps(e))["inputs"]["radar"]["radar_bucket"] > 0 for e in runs["buckets"][1])
    assert {_radar(e)["radar_bucket"] for e in runs["full"][1]} == {1024}  # buckets off: full size


def test_bucket_detections_equal_the_full_size_graphs_within_fp32_tolerance(runs):
    for a, b in zip(runs["buckets"][0], runs["full"][0]):
        assert a.sample_token == b.sample_token and a.status == b.status
        assert np.array_equal(a.labels, b.labels)
        for name, x, y in (("boxes", a.boxes, b.boxes), ("scores", a.scores, b.scores)):
            score, worst = judged_error(y, x, tolerance_for("fp32-chain", name))
            assert score <= 1.0, f"{a.sample_token} {name}: {worst}"


def test_bucket_radar_feats_equal_the_full_size_graph_on_the_valid_points(tiny_export, small_recording):
    m = Manifest.load(tiny_export)
    backend = make_backend("ort", m, "fp32")
    with Detector.from_export(tiny_export) as det:
        frame = load_frame(next(iter(_frames(det, small_recording))))
    full = RadarPreprocessor.from_config(m.config)(frame)
    bucket = RadarPreprocessor.from_config(m.config, buckets=backend.radar_buckets)(frame)
    n = int(full.valid.sum())
    assert bucket.points.shape[0] == 768 and n <= 768
    a = backend.run("radar_encoder", bucket.arrays)["radar_feats"][:n]
    b = backend.run("radar_encoder", full.arrays)["radar_feats"][:n]
    score, worst = judged_error(b, a, tolerance_for("fp32", "radar_feats"))
    assert score <= 1.0, worst


def test_an_export_without_buckets_runs_its_full_size_graphs(tiny_export, small_recording, tmp_path):
    """A manifest written before radar buckets (no radar_buckets entries) still loads and runs."""
    old = tmp_path / "export"
    old.mkdir()
    os.symlink(tiny_export / "fp32", old / "fp32")
    data = json.loads((tiny_export / MANIFEST_NAME).read_text())
    for block in data["precisions"].values():
        block.pop("radar_buckets", None)
    data["validation"].pop("radar_buckets", None)
    (old / MANIFEST_NAME).write_text(json.dumps(data))
    with Detector.from_export(old, schedule="sequential") as det:
        frame = next(iter(_frames(det, small_recording)))
        dets = det.step(frame)
        assert det.backend.radar_buckets == () and dets.status.value == "ok"
        assert det.statuses[0].inputs["radar"]["radar_bucket"] == 1024


def _stand_in_export(dummy, out, points=256):
    """The stand-in export (1024 slots) plus stand-in radar/decoder graphs at `points` slots."""
    import onnx

    dummy.write_dummy_export(out)
    cfg, rng = dummy.tiny_cfg(), np.random.default_rng(1)
    small = bucket_config(cfg, points)
    specs = graph_specs(small)
    files = {"radar_encoder": dummy.radar_graph(specs["radar_encoder"], rng)}
    files["fusion_decoder"] = dummy.decoder_graph(specs["fusion_decoder"], small, rng)
    for g, model in files.items():
        onnx.save(model, out / f"{g}.p{points}.onnx")
    full = {g: f"{g}.fp32.onnx" for g in GRAPH_NAMES}
    buckets = {"fp32": {points: {g: f"{g}.p{points}.onnx" for g in files}}}
    write_manifest(out, cfg=cfg, graph_files={"fp32": full}, ops_mode="standard", radar_buckets=buckets)
    return cfg


def _radar_feeds(cfg, slots):
    pts = np.zeros((slots, 7), np.float32)
    valid = np.arange(slots) < 10
    pts[valid, :2] = 5.0
    return {"radar_points": pts, "radar_valid": valid, **radar_indices(bucket_config(cfg, slots), pts, valid)}


def test_the_backend_runs_the_graph_of_the_feeds_slot_count(dummy, tmp_path):
    cfg = _stand_in_export(dummy, tmp_path)
    backend = make_backend("ort", Manifest.load(tmp_path), "fp32")
    assert backend.radar_buckets == (256,) and backend.describe()["radar_buckets"] == [256]
    for slots in (256, 1024):
        assert backend.run("radar_encoder", _radar_feeds(cfg, slots))["radar_feats"].shape[0] == slots
    with pytest.raises(SessionError, match=r"radar_points.*\(1024, 7\)"):
        backend.run("radar_encoder", _radar_feeds(cfg, 300))  # no such bucket: the full-size check names it


def test_buckets_opened_on_first_use_open_when_a_frame_needs_them(dummy, tmp_path):
    cfg = _stand_in_export(dummy, tmp_path)
    backend = make_backend("ort", Manifest.load(tmp_path), "fp32", buckets_ahead=False)
    assert backend.radar_buckets == (256,) and backend.describe()["radar_buckets_opened"] == []
    backend.run("radar_encoder", _radar_feeds(cfg, 1024))
    assert backend.describe()["radar_buckets_opened"] == []  # the full-size graphs are not a bucket
    backend.run("radar_encoder", _radar_feeds(cfg, 256))
    assert backend.describe()["radar_buckets_opened"] == [256]


def test_buckets_are_opened_ahead_by_default(dummy, tmp_path):
    _stand_in_export(dummy, tmp_path)
    assert make_backend("ort", Manifest.load(tmp_path), "fp32").describe()["radar_buckets_opened"] == [256]


def test_each_bucket_is_opened_once_whatever_the_threads_asking():
    from concurrent.futures import ThreadPoolExecutor

    from sparc.runtime.engine.backends.base import RadarBuckets

    opened = []
    buckets = RadarBuckets((256, 512), lambda s: opened.append(s) or {"graph": s}, ahead=False)
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda s: buckets[s]["graph"], [512] * 8 + [256] * 8))
    assert got == [512] * 8 + [256] * 8 and sorted(opened) == [256, 512]


def test_opened_on_first_use_a_recording_gives_the_same_detections(tiny_export, small_recording, runs):
    with Detector.from_export(tiny_export, schedule="sequential", buckets_ahead=False) as det:
        dets = list(det.run(_frames(det, small_recording)))
        assert det.backend.describe()["radar_buckets_opened"] == [768]
    for a, b in zip(runs["buckets"][0], dets, strict=True):
        np.testing.assert_array_equal(a.boxes, b.boxes)
