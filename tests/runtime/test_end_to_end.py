"""sparc-init -> sparc-export -> sparc-run on a generated recording, with the real (test-sized) tiny model.

One export is shared by every test (conftest.tiny_export); ORT runs go through `sparc.runtime.apps.run.main`
in this process (torch is not needed for them), the torch backend through the same Runner.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from sparc.runtime.apps.report import EXIT_OK
from sparc.runtime.apps.run import main
from sparc.runtime.engine.detector import Detector
from sparc.runtime.engine.scheduler import Runner
from sparc.runtime.engine.schedules import SCHEDULES
from sparc.runtime.engine.timing import Timings
from sparc.runtime.io.recording import open_recording
from sparc.runtime.postprocess.submission import check_submission
from sparc.runtime.preprocess.memory import MemoryState

from .conftest import sparc_run_argv

DECODER_OUTS = ("scores", "labels", "boxes", "box_valid")
COMPARED = (
    "img_feats_s16",
    "img_feats_s32",
    "radar_feats",
    "new_mem_embed",
    "new_mem_ref",
    "new_mem_vel",
    "new_mem_age",
    "new_mem_pose",
)


def _cli(export, rec, out, *extra) -> dict:
    args = sparc_run_argv(export, rec, out, *extra)
    assert main(args) == EXIT_OK
    return {
        "results": json.loads((out / "results.json").read_text()),
        "text": (out / "results.json").read_text(),
        "report": json.loads((out / "results.latency.json").read_text()),
    }


@pytest.fixture(scope="module")
def schedule_runs(tiny_export, small_recording, tmp_path_factory):
    """The validation split under every schedule (ORT, fp32)."""
    return {
        s: _cli(
            tiny_export,
            small_recording,
            tmp_path_factory.mktemp(s),
            "--split",
            "synthetic_val",
            "--schedule",
            s,
        )
        for s in SCHEDULES
    }


def _split_tokens(rec, split):
    root = rec / "v1.0-mini"
    scenes = json.loads((root / "splits.json").read_text())[split]
    tokens = {
        s["token"]: s["name"] for s in json.loads((root / "scene.json").read_text()) if s["name"] in scenes
    }
    return [s["token"] for s in json.loads((root / "sample.json").read_text()) if s["scene_token"] in tokens]


def test_devkit_detection_eval_accepts_the_results(schedule_runs, small_recording, tmp_path):
    from nuscenes import NuScenes
    from nuscenes.eval.detection.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval

    path = tmp_path / "results.json"
    path.write_text(schedule_runs["sequential"]["text"])
    nusc = NuScenes(version="v1.0-mini", dataroot=str(small_recording), verbose=False)
    ev = DetectionEval(
        nusc,
        config_factory("detection_cvpr_2019"),
        str(path),
        eval_set="synthetic_val",
        output_dir=str(tmp_path / "eval"),
        verbose=False,
    )
    metrics, _ = ev.evaluate()
    assert set(ev.sample_tokens) == set(_split_tokens(small_recording, "synthetic_val"))
    summary = metrics.serialize()
    assert 0.0 <= summary["mean_ap"] <= 1.0 and 0.0 <= summary["nd_score"] <= 1.0


def test_results_are_a_valid_submission_for_every_sample(schedule_runs, small_recording):
    from nuscenes.eval.detection.constants import ATTRIBUTE_NAMES, DETECTION_NAMES

    doc = schedule_runs["sequential"]["results"]
    tokens = _split_tokens(small_recording, "synthetic_val")
    assert check_submission(doc, DETECTION_NAMES, ATTRIBUTE_NAMES, tokens) == []
    assert all(len(doc["results"][t]) > 0 for t in tokens)


def test_schedules_agree_exactly(schedule_runs):
    texts = {s: r["text"] for s, r in schedule_runs.items()}
    assert texts["concurrent"] == texts["sequential"]
    assert texts["pipelined"] == texts["sequential"]


def test_report_has_every_stage_and_a_status_per_frame(schedule_runs):
    report = schedule_runs["pipelined"]["report"]
    assert report["counts"] == {"ok": 6, "degraded": 0, "failed": 0}
    stages = report["latency"]["stages"]
    for name in ("camera_backbone", "radar_encoder", "fusion_decoder", "camera_preprocess", "postprocess"):
        assert stages[name]["n"] == 5 and stages[name]["p99"] >= stages[name]["p50"] > 0
    assert report["backend"]["custom_ops"]  # the kernel plan (kernels or fallback) is recorded


def test_scene_alone_equals_scene_after_another(schedule_runs, tiny_export, small_recording, tmp_path):
    alone = _cli(tiny_export, small_recording, tmp_path, "--scenes", "scene-0002", "--schedule", "sequential")
    both = schedule_runs["sequential"]["results"]["results"]
    assert alone["results"]["results"] and all(
        both[t] == boxes for t, boxes in alone["results"]["results"].items()
    )


def _runner_outputs(export, rec, frames_filter, max_gap=2.0, keep=DECODER_OUTS, **options):
    """Decoder outputs per sample of a Runner (a Detector's backend and preprocessors) over the
    (filtered) frames of synthetic_val."""
    det = Detector.from_export(export, **options)
    source = open_recording(rec, "v1.0-mini", config=det, split="synthetic_val")
    outs = {}
    runner = Runner(
        det.backend,
        det.camera_pre,
        det.radar_pre,
        MemoryState(det.backend.specs["fusion_decoder"], max_gap),
        det.config.class_names,
        schedule="sequential",
        timings=Timings(),
        on_outputs=lambda st, fr, a: outs.__setitem__(fr.sample_token, {k: a[k].copy() for k in keep}),
    )
    runner.run(frames_filter(list(source)))
    return outs, runner.statuses, det.manifest


def test_ort_and_torch_backends_agree_frame_by_frame(tiny_export, small_recording):
    """Same frames, same preprocessing, each backend with its own memory: every graph output of every
    frame within the exporter's FP32 tolerance (top-k rows matched as the export validation does)."""
    from sparc.export.tolerance import FP32_DETECTION_TOLERANCE
    from sparc.export.validate import aligned, metrics, tolerance_for

    first_scene = lambda frames: [f for f in frames if f.scene_name == "scene-0001"]  # noqa: E731
    ckpt = str(tiny_export.parent / "tiny.pt")
    names = (*DECODER_OUTS, *COMPARED)
    ort_out, _, _ = _runner_outputs(tiny_export, small_recording, first_scene, keep=names)
    torch_out, _, _ = _runner_outputs(
        tiny_export, small_recording, first_scene, backend="torch", checkpoint=ckpt, keep=names
    )
    assert ort_out.keys() == torch_out.keys() and len(ort_out) == 3
    for token in torch_out:
        ref, test = torch_out[token], ort_out[token]
        test, _ = aligned("fusion_decoder", ref, test, "fp32")
        for name in names:
            if ref[name].dtype.kind in "biu":
                assert np.array_equal(ref[name], test[name]), (token, name)
                continue
            tol = tolerance_for("fp32", name)
            max_abs = metrics(ref[name], test[name])[0]
            limit = tol.limit(float(np.abs(ref[name]).max()))
            if name in ("boxes", "new_mem_ref"):  # positions: held to the FP32 detection gate (1 mm)
                limit = max(limit, FP32_DETECTION_TOLERANCE["centre_m_p95"])
            assert max_abs <= limit, (
                token,
                name,
                max_abs,
                tol.describe(),
            )


def test_killed_run_leaves_the_finished_frames(schedule_runs, tiny_export, small_recording, tmp_path):
    out = tmp_path / "results.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sparc.runtime.apps.run",
            str(tiny_export),
            "--data",
            str(small_recording),
            "--split",
            "synthetic_val",
            "--out",
            str(out),
            "--no-progress",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    end = time.time() + 120
    done = {}
    while time.time() < end and proc.poll() is None and len(done) < 2:
        try:
            done = json.loads(out.read_text())["results"]
        except (OSError, ValueError):
            pass
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = json.loads(out.read_text())["results"]
    full = schedule_runs["sequential"]["results"]["results"]
    assert 2 <= len(done) < len(full)
    assert all(full[t] == boxes for t, boxes in done.items())


def test_faults_scene_every_broken_input_is_reported_and_the_run_completes(
    tiny_export, small_recording, tmp_path
):
    run = _cli(tiny_export, small_recording, tmp_path, "--split", "synthetic_faults")
    frames = {f["sample_token"]: f for f in run["report"]["frames"]}
    for fault in json.loads((small_recording / "faults.json").read_text()):
        frame = frames[fault["sample_token"]]
        assert frame["status"] in ("degraded", "failed"), fault
        assert any(
            fault["channel"] in r and os.path.basename(fault["file"]) in r for r in frame["reasons"]
        ), (fault["kind"], frame["reasons"])
    assert run["report"]["ended"] == "complete"
    assert list(run["results"]["results"]) == list(frames)


def test_real_export_runs_where_torch_cannot_be_imported(tiny_export, small_recording, tmp_path):
    code = textwrap.dedent(f"""
        import importlib.abc, sys

        class _NoTorch(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name == "torch" or name.startswith("torch."):
                    raise ImportError("torch is blocked")

        sys.meta_path.insert(0, _NoTorch())
        from sparc.runtime.apps.run import main
        rc = main([{str(tiny_export)!r}, "--data", {str(small_recording)!r}, "--split", "synthetic_val",
                   "--max-frames", "2", "--out", {str(tmp_path / "r.json")!r}, "--no-progress"])
        assert "torch" not in sys.modules
        sys.exit(rc)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(json.loads((tmp_path / "r.json").read_text())["results"]) == 2
