"""--backend openvino: its f32 graphs agree with ONNX Runtime within the export's tolerances (the radar
encoder too, now that its int64 serialization work is done in the preprocessing and fed as int32), a
graph whose OpenVINO validation failed runs in ONNX Runtime (reported; tested with an injected failing
record), `best` picks per graph from the recorded validation, and a missing openvino package gives the
typed error."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

from sparc.export.validate import detection_match, judged_error, run_chain, tolerance_for
from sparc.runtime.engine.backends import make_backend
from sparc.runtime.engine.backends.base import BackendError
from sparc.runtime.engine.manifest import Manifest, file_sha256
from sparc.spec import initial_state
from sparc.synth.frames import synthetic_frames

openvino = pytest.importorskip("openvino", reason="the openvino extra is not installed")
# `best` from the planted records' times (conftest.py: export_times)
pytestmark = pytest.mark.usefixtures("export_times")


@pytest.fixture(scope="module")
def manifest(tiny_export):
    return Manifest.load(tiny_export)


@pytest.fixture(scope="module")
def backends(manifest):
    """(ONNX Runtime fp32, OpenVINO fp32) backends of the tiny export, radar buckets included."""
    return make_backend("ort", manifest, "fp32"), make_backend("openvino", manifest, "fp32")


@pytest.fixture(scope="module")
def chains(manifest, backends):
    """ONNX Runtime's fp32 chain and OpenVINO f32 graphs on ORT's inputs of each graph."""
    cfg = manifest.config
    ort, ov = backends
    frames = synthetic_frames(cfg, num_frames=2, seed=0)
    ref = run_chain(ort.run, cfg, "fp32", frames)
    test = []
    state = initial_state(ov.specs["fusion_decoder"])
    for frame, r in zip(frames, ref):
        avail = {**frame, **r, **state}
        outs = {**ov.run("camera_backbone", avail), **ov.run("radar_encoder", avail)}
        outs.update(
            ov.run(
                "fusion_decoder",
                {**avail, **{k: r[k] for k in ("img_feats_s16", "img_feats_s32", "radar_feats")}},
            )
        )
        test.append(outs)
        state = {s_in: r[s_out] for s_in, s_out in ov.specs["fusion_decoder"].state_pairs()}
    return cfg, ref, test


def test_camera_backbone_f32_matches_ort_within_the_fp32_tolerance(chains):
    _, ref, test = chains
    for r, t in zip(ref, test):
        for name in ("img_feats_s16", "img_feats_s32"):
            score, worst = judged_error(r[name], t[name], tolerance_for("fp32", name))
            assert score <= 1.0, f"{name}: {worst}"


def test_fusion_decoder_f32_matches_ort_at_detection_level(chains):
    cfg, ref, test = chains
    d = detection_match(cfg, ref, test, "openvino f32 vs onnxruntime fp32")
    assert d["passed"], d


def test_radar_encoder_f32_matches_ort_within_the_fp32_tolerance(chains):
    """OpenVINO's CPU plugin computes int64 in int32; the 48-bit serialization codes now stay outside
    the graph (int32 permutations and pooling indices are fed), so the graphs agree."""
    _, ref, test = chains
    for r, t in zip(ref, test):
        score, worst = judged_error(r["radar_feats"], t["radar_feats"], tolerance_for("fp32", "radar_feats"))
        assert score <= 1.0, worst


def test_a_radar_bucket_graph_first_run_after_every_compile_matches_ort(manifest, backends):
    """The backend's last compile (a decoder, subnormals flushed) leaves the calling thread in
    denormals-as-zero, where OpenVINO's integer Where goes wrong; the bucket's radar encoder, never run
    before (no check frame at bucket size), still gives ONNX Runtime's features."""
    from sparc.runtime.preprocess.radar_order import radar_indices
    from sparc.spec import bucket_config

    ort, ov = backends
    slots = ov.radar_buckets[0]
    frame = synthetic_frames(manifest.config, num_frames=1, seed=1)[0]
    points, valid = frame["radar_points"][:slots], frame["radar_valid"][:slots]  # (slots, 7), (slots,)
    assert 0 < valid.sum() < slots
    feeds = {"radar_points": points, "radar_valid": valid}
    feeds.update(radar_indices(bucket_config(manifest.config, slots), points, valid))
    want, got = ort.run("radar_encoder", feeds)["radar_feats"], ov.run("radar_encoder", feeds)["radar_feats"]
    score, worst = judged_error(want, got, tolerance_for("fp32", "radar_feats"))
    assert score <= 1.0, worst


def _with_records(tiny_export, tmp_path, records):
    """A copy of the export (graph files linked) whose manifest holds these OpenVINO records."""
    out = tmp_path / "export"
    out.mkdir()
    os.symlink(tiny_export / "fp32", out / "fp32")
    os.symlink(tiny_export / "check", out / "check")
    data = json.loads((tiny_export / "manifest.json").read_text())
    data["backend_validation"] = {"openvino": records}
    (out / "manifest.json").write_text(json.dumps(data))
    return Manifest.load(out)


def _rec(passed, ms):
    return {"passed": passed, "ms": ms, "worst": "x: y"}


RECORDS = {
    "camera_backbone": {"fp32": _rec(True, 300.0), "bf16": _rec(True, 50.0)},
    "radar_encoder": {"fp32": _rec(False, 17.0), "bf16": _rec(False, 13.0)},  # injected failures
    "fusion_decoder": {"fp32": _rec(True, 290.0), "bf16": _rec(False, 160.0)},
}


def test_best_picks_per_graph_and_falls_back_to_ort_reported(tiny_export, tmp_path, monkeypatch):
    monkeypatch.setattr("sparc.runtime.engine.backends.base.native_bf16", lambda: True)
    m = _with_records(tiny_export, tmp_path, RECORDS)
    be = make_backend("openvino", m, "best")
    got = {g: (s["runner"], s["precision"]) for g, s in be.describe()["graphs"].items()}
    assert got == {
        "camera_backbone": ("openvino", "bf16"),
        "radar_encoder": ("ort", "fp32"),
        "fusion_decoder": ("openvino", "fp32"),
    }
    assert "failed on OpenVINO" in be.describe()["graphs"]["radar_encoder"]["reason"]
    assert "radar_encoder=ort/fp32" in be.label()
    ort = make_backend("ort", m, "fp32")
    frame = synthetic_frames(m.config, num_frames=1, seed=1)[0]
    np.testing.assert_array_equal(
        be.run("radar_encoder", frame)["radar_feats"], ort.run("radar_encoder", frame)["radar_feats"]
    )


def test_best_never_picks_bf16_on_a_cpu_without_native_bf16(tiny_export, tmp_path, monkeypatch):
    from sparc.runtime.engine.backends.openvino import plan

    monkeypatch.setattr("sparc.runtime.engine.backends.base.native_bf16", lambda: False)
    records = {g: {"fp32": _rec(True, 400.0), "bf16": _rec(True, 100.0)} for g in RECORDS}
    got = {g: s["precision"] for g, s in plan(_with_records(tiny_export, tmp_path, records), "best").items()}
    assert set(got.values()) == {"fp32"}


def test_a_precision_the_export_could_not_check_runs_only_when_asked_for(tiny_export, tmp_path, monkeypatch):
    from sparc.runtime.engine.backends.openvino import plan

    monkeypatch.setattr("sparc.runtime.engine.backends.base.native_bf16", lambda: True)
    unchecked = {"passed": None, "ms": None, "worst": "not validated: no native bf16 on the export's CPU"}
    records = {g: {"fp32": _rec(True, 400.0), "bf16": dict(unchecked)} for g in RECORDS}
    m = _with_records(tiny_export, tmp_path, records)
    assert {s["precision"] for s in plan(m, "best").values()} == {"fp32"}
    asked = plan(m, "bf16")["fusion_decoder"]
    assert asked["precision"] == "bf16" and "no native bf16 on the export's CPU" in asked["reason"]


def test_explicit_precision_that_failed_uses_the_one_that_passed(tiny_export, tmp_path):
    m = _with_records(tiny_export, tmp_path, RECORDS)
    plan = make_backend("openvino", m, "bf16").plan
    assert plan["fusion_decoder"]["precision"] == "fp32" and "bf16 failed" in plan["fusion_decoder"]["reason"]
    assert plan["camera_backbone"]["precision"] == "bf16"


def test_best_keeps_fp32_unless_another_precision_is_clearly_faster(tiny_export, tmp_path):
    from sparc.runtime.engine.backends.openvino import plan

    records = {
        "camera_backbone": {"fp32": _rec(True, 400.0), "int8": _rec(True, 160.0)},
        "radar_encoder": {"fp32": _rec(True, 11.9), "int8": _rec(True, 11.4)},  # within the noise
        "fusion_decoder": {"fp32": _rec(True, 260.0), "int8": _rec(True, 290.0)},
    }
    got = {g: s["precision"] for g, s in plan(_with_records(tiny_export, tmp_path, records), "best").items()}
    assert got == {"camera_backbone": "int8", "radar_encoder": "fp32", "fusion_decoder": "fp32"}


def _with_check_frames(tiny_export, tmp_path, plant=None):
    """A copy of the export (graph files linked) whose check frames are copied, `plant(graph, arrays)`
    editing them (their SHA-256 recorded anew); plant=False: a manifest without check frames."""
    out = tmp_path / "export"
    out.mkdir()
    os.symlink(tiny_export / "fp32", out / "fp32")
    data = json.loads((tiny_export / "manifest.json").read_text())
    if plant is False:
        del data["check_data"]
    else:
        (out / "check").mkdir()
        for g, entry in data["check_data"].items():
            with np.load(tiny_export / entry["file"]) as z:
                arrays = {k: z[k] for k in z.files}
            if plant:
                plant(g, arrays)
            np.savez(out / entry["file"], **arrays)
            entry["sha256"] = file_sha256(out / entry["file"])
    (out / "manifest.json").write_text(json.dumps(data))
    return Manifest.load(out)


def test_every_openvino_graph_passes_its_check_on_this_cpu(manifest):
    be = make_backend("openvino", manifest, "fp32")
    for g, step in be.describe()["graphs"].items():
        assert step["runner"] == "openvino", (g, step)
        assert step["check"].startswith("checked on this CPU: passed"), (g, step)


def test_the_report_names_the_bag_sum_implementation_the_decoder_reaches(manifest):
    native_ops = make_backend("openvino", manifest, "fp32").describe()["native_ops"]
    assert native_ops["BilinearBagSum"].startswith(("native kernel", "EmbeddingBagPackedSum")), native_ops


def test_a_planted_wrong_column_moves_that_graph_to_ort_with_the_reason(tiny_export, tmp_path):
    def plant(graph, arrays):
        if graph == "fusion_decoder":
            arrays["out.boxes"][:, 6] += 1.0  # the reference's yaw, off by 1 rad

    m = _with_check_frames(tiny_export, tmp_path, plant)
    be = make_backend("openvino", m, "fp32")
    step = be.describe()["graphs"]["fusion_decoder"]
    assert step["runner"] == "ort" and "boxes[:, 6]" in step["reason"], step
    assert [g for g, s in be.plan.items() if s["runner"] == "ort"] == ["fusion_decoder"]
    assert "fusion_decoder=ort/fp32 (OpenVINO failed its check on this CPU)" in be.label()
    assert all(type(b["fusion_decoder"]).__name__ == "GraphSession" for b in be.buckets.values())


def test_the_verdict_is_cached_per_cpu_and_openvino_version(manifest, check_cache):
    from sparc.runtime.engine.backends.openvino_check import cpu_id

    first = make_backend("openvino", manifest, "fp32").describe()["graphs"]["fusion_decoder"]["check"]
    second = make_backend("openvino", manifest, "fp32").describe()["graphs"]["fusion_decoder"]["check"]
    assert "(cached)" not in first and "(cached)" in second
    keys = json.loads(check_cache.read_text())
    assert len(keys) == 3 and all(cpu_id() in k and openvino.__version__ in k for k in keys)


def test_an_export_without_check_frames_runs_unchecked_and_says_so(tiny_export, tmp_path):
    be = make_backend("openvino", _with_check_frames(tiny_export, tmp_path, plant=False), "fp32")
    assert all(s["check"].startswith("not checked on this CPU") for s in be.describe()["graphs"].values())


def test_missing_openvino_names_the_extra(manifest, monkeypatch):
    monkeypatch.setitem(sys.modules, "openvino", None)  # import openvino -> ImportError
    with pytest.raises(BackendError, match=r"sparc-deploy\[openvino\]"):
        make_backend("openvino", manifest, "best")


def test_feeds_are_checked_like_ort(manifest):
    be = make_backend("openvino", manifest, "fp32")
    with pytest.raises(Exception, match="radar_points"):
        be.run("radar_encoder", {"radar_points": np.zeros((3, 7), np.float32)})


def test_grouped_bag_sum_runs_as_an_openvino_operation_equal_to_its_onnx_body(tmp_path):
    import onnx
    import onnxruntime

    from sparc.export.op_models import grouped_bag_sum_model
    from sparc.runtime.engine.backends.openvino_graph import compile_config, read_graph

    model = grouped_bag_sum_model(rows=40, channels=16, bags=6, groups=4, samples=10)
    path = tmp_path / "bag_sum.onnx"
    onnx.save(model, str(path))
    core = openvino.Core()
    ov_model = read_graph(core, path, native=False)  # the conversion (the native kernel: test_native_bag_sum)
    assert "EmbeddingBagPackedSum" in {op.get_type_name() for op in ov_model.get_ops()}
    rng = np.random.default_rng(0)
    feeds = {
        "table": rng.normal(size=(40, 16)).astype(np.float32),
        "idx": rng.integers(0, 40, (6, 10)),
        "weights": rng.random((6, 4, 10)).astype(np.float32),
    }
    got = core.compile_model(ov_model, "CPU", compile_config("fp32", 1))(feeds)[0]
    want = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, feeds)[0]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_the_decoder_flushes_subnormals_to_zero_and_the_radar_encoder_does_not():
    from onnx import TensorProto, helper

    from sparc.runtime.engine.backends.openvino_graph import DENORMALS_OPTIMIZATION, compile_config

    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [4])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [4])
    graph = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "relu", [x], [y])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    core = openvino.Core()
    flags = {
        g: core.compile_model(
            core.read_model(model.SerializeToString()), "CPU", compile_config("fp32", 1, g)
        ).get_property(DENORMALS_OPTIMIZATION)
        for g in ("fusion_decoder", "radar_encoder")
    }
    assert flags == {"fusion_decoder": True, "radar_encoder": False}
