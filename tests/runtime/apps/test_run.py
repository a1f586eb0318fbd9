"""`sparc-run` on stand-in graphs and a generated recording: options, outputs, exits, interruption."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from sparc.config import NUSCENES_CLASSES
from sparc.runtime.apps.report import EXIT_INTERRUPTED, EXIT_OK, EXIT_SETUP, EXIT_STOPPED
from sparc.runtime.apps.run import build_parser, main
from sparc.runtime.engine.timing import STAGES
from sparc.runtime.postprocess.submission import check_submission
from sparc.synth.rig import NUSCENES_ATTRIBUTES

from ..conftest import sparc_run_argv

ATTRS = list(NUSCENES_ATTRIBUTES)


def _split_tokens(rec, split):
    root = rec / "v1.0-mini"
    scenes = json.loads((root / "splits.json").read_text())[split]
    scene_tokens = {s["token"] for s in json.loads((root / "scene.json").read_text()) if s["name"] in scenes}
    return {
        s["token"] for s in json.loads((root / "sample.json").read_text()) if s["scene_token"] in scene_tokens
    }


_args = sparc_run_argv


def test_help_explains_every_option(capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for opt in (
        "--data",
        "--version",
        "--split",
        "--scenes",
        "--format",
        "--precision",
        "--schedule",
        "--backend",
        "--threads",
        "--out",
        "--latency",
        "--trace",
        "--providers",
        "--max-gap",
        "--decode",
        "--intrinsic-scale",
        "--no-radar-buckets",
    ):
        assert opt in text
    assert "pipelined" in text and "torch" in text and "Perfetto" in text


def test_mcap_foxglove_is_a_documented_recording_format():
    parser = build_parser()
    assert (
        parser.parse_args(["EXPORT", "--data", "x.mcap", "--format", "mcap-foxglove"]).format
        == "mcap-foxglove"
    )
    assert "mcap-foxglove: --data must be a Foxglove protobuf MCAP file" in " ".join(
        parser.format_help().split()
    )


def test_run_writes_results_report_and_trace(dummy_export, small_recording, tmp_path, capsys):
    code = main(
        _args(
            dummy_export,
            small_recording,
            tmp_path,
            "--split",
            "synthetic_val",
            "--trace",
            str(tmp_path / "trace.json"),
        )
    )
    assert code == EXIT_OK
    doc = json.loads((tmp_path / "results.json").read_text())
    tokens = _split_tokens(small_recording, "synthetic_val")
    assert check_submission(doc, NUSCENES_CLASSES, ATTRS, tokens) == []
    assert doc["meta"]["use_camera"] and doc["meta"]["use_radar"] and not doc["meta"]["use_lidar"]
    report = json.loads((tmp_path / "results.latency.json").read_text())
    assert report["ended"] == "complete" and len(report["frames"]) == len(tokens)
    assert set(report["latency"]["stages"]) == set(STAGES)
    assert {f["status"] for f in report["frames"]} == {"ok"}
    trace = json.loads((tmp_path / "trace.json").read_text())
    assert {e["name"] for e in trace["traceEvents"] if e["ph"] == "X"} == set(STAGES)
    table = capsys.readouterr().out
    assert "camera_backbone" in table and "concurrency_saved" in table


@pytest.fixture(scope="module")
def faults_run(dummy_export, small_recording, tmp_path_factory):
    out = tmp_path_factory.mktemp("faults_run")
    assert main(_args(dummy_export, small_recording, out, "--split", "synthetic_faults")) == EXIT_OK
    report = json.loads((out / "results.latency.json").read_text())
    return report, json.loads((out / "results.json").read_text())


@pytest.mark.parametrize(
    "kind", ["missing_jpeg", "wrong_size_jpeg", "truncated_pcd", "nan_pcd", "empty_pcd", "oversized_pcd"]
)
def test_faults_scene_input_is_reported_with_its_sensor(kind, faults_run, small_recording):
    report, _ = faults_run
    fault = next(f for f in json.loads((small_recording / "faults.json").read_text()) if f["kind"] == kind)
    frame = {f["sample_token"]: f for f in report["frames"]}[fault["sample_token"]]
    assert frame["status"] in ("degraded", "failed")
    assert any(fault["channel"] in r and os.path.basename(fault["file"]) in r for r in frame["reasons"]), (
        frame["reasons"]
    )


def test_faults_scene_run_completes_with_every_frame_written(faults_run):
    report, results = faults_run
    assert report["ended"] == "complete" and report["counts"]["degraded"] >= 2
    assert [f["sample_token"] for f in report["frames"]] == list(results["results"])


def test_on_error_fail_stops_at_the_first_bad_frame(dummy_export, small_recording, tmp_path):
    code = main(
        _args(dummy_export, small_recording, tmp_path, "--split", "synthetic_faults", "--on-error", "fail")
    )
    assert code == EXIT_STOPPED
    report = json.loads((tmp_path / "results.latency.json").read_text())
    assert report["ended"].startswith("stopped") and report["frames"][-1]["status"] == "failed"


def test_missing_export_is_a_setup_error(small_recording, tmp_path, capsys):
    assert main(_args(tmp_path / "nope", small_recording, tmp_path)) == EXIT_SETUP
    assert "sparc-export" in capsys.readouterr().err


def test_precision_not_exported_is_a_setup_error(dummy_export, small_recording, tmp_path, capsys):
    assert main(_args(dummy_export, small_recording, tmp_path, "--precision", "fp16")) == EXIT_SETUP
    assert "fp16" in capsys.readouterr().err


def test_unknown_scene_is_a_setup_error(dummy_export, small_recording, tmp_path, capsys):
    assert main(_args(dummy_export, small_recording, tmp_path, "--scenes", "scene-9999")) == EXIT_SETUP
    assert "scene-9999" in capsys.readouterr().err


def _spawn(args):
    return subprocess.Popen(
        [sys.executable, "-m", "sparc.runtime.apps.run", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_frames(path, n, proc, timeout=60):
    end = time.time() + timeout
    while time.time() < end and proc.poll() is None:
        try:
            if len(json.loads(path.read_text())["results"]) >= n:
                return
        except (OSError, ValueError):
            pass
        time.sleep(0.02)
    raise AssertionError(f"{n} frames not written in {timeout} s")


def test_killed_run_leaves_a_valid_results_file(dummy_export, small_recording, tmp_path):
    proc = _spawn(_args(dummy_export, small_recording, tmp_path, "--split", "synthetic_all"))
    _wait_for_frames(tmp_path / "results.json", 2, proc)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    doc = json.loads((tmp_path / "results.json").read_text())
    assert 2 <= len(doc["results"]) < 9
    assert check_submission(doc, NUSCENES_CLASSES, ATTRS) == []


def test_sigterm_finishes_like_ctrl_c(dummy_export, small_recording, tmp_path):
    proc = _spawn(_args(dummy_export, small_recording, tmp_path, "--split", "synthetic_all"))
    _wait_for_frames(tmp_path / "results.json", 2, proc)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_INTERRUPTED
    report = json.loads((tmp_path / "results.latency.json").read_text())
    done = json.loads((tmp_path / "results.json").read_text())["results"]
    assert report["ended"] == "interrupted"
    assert [f["sample_token"] for f in report["frames"] if f["status"] != "failed"] == list(done)
    assert "latency in ms" in out


# --- --repeat: a long run over a short recording ---------------------------------------------------


@pytest.fixture(scope="module")
def repeat_run(dummy_export, small_recording, tmp_path_factory):
    """sparc-run --repeat 3 on the validation split: (report, submission)."""
    out = tmp_path_factory.mktemp("repeat_run")
    assert (
        main(_args(dummy_export, small_recording, out, "--split", "synthetic_val", "--repeat", "3"))
        == EXIT_OK
    )
    report = json.loads((out / "results.latency.json").read_text())
    return report, json.loads((out / "results.json").read_text())


def test_repeat_reports_every_frame_once_per_pass_with_its_loop(repeat_run, small_recording):
    report, _ = repeat_run
    tokens = [f["sample_token"] for f in report["frames"] if f["loop"] == 0]
    assert set(tokens) == _split_tokens(small_recording, "synthetic_val") and report["repeat"] == 3
    assert [(f["loop"], f["sample_token"]) for f in report["frames"]] == [
        (k, t) for k in range(3) for t in tokens
    ]


def test_repeat_writes_one_submission_entry_per_sample(repeat_run):
    report, results = repeat_run
    assert list(results["results"]) == [f["sample_token"] for f in report["frames"] if f["loop"] == 0]


def test_report_counts_what_the_memory_did_over_the_frames(repeat_run):
    report, _ = repeat_run
    starts = len({(f["loop"], f["scene"]) for f in report["frames"]})  # every scene of every pass
    assert report["memory"] == {"carried": len(report["frames"]) - starts, "scene_start": starts}


def test_time_gaps_are_counted_in_the_report_and_named_on_stderr(
    dummy_export, small_recording, tmp_path, capsys
):
    argv = _args(dummy_export, small_recording, tmp_path, "--scenes", "scene-0001", "--max-gap", "0.1")
    assert main(argv) == EXIT_OK
    report = json.loads((tmp_path / "results.latency.json").read_text())
    assert report["memory"] == {"scene_start": 1, "time_gap": 2}
    assert [f["status"] for f in report["frames"]][1:] == ["degraded", "degraded"]
    assert "memory was reset on 2 time or pose faults (time_gap 2)" in capsys.readouterr().err


def test_frame_report_records_the_process_rss_mb(repeat_run):
    report, _ = repeat_run
    assert all(f["rss_mb"] > 0 for f in report["frames"])


def test_repeat_with_workers_is_refused_naming_the_option(dummy_export, small_recording, tmp_path, capsys):
    code = main(_args(dummy_export, small_recording, tmp_path, "--repeat", "2", "--workers", "2"))
    assert code == EXIT_SETUP and "--repeat 2 not supported with --workers" in capsys.readouterr().err
    assert not (tmp_path / "results.json").exists()


def test_repeat_with_render_is_refused_by_the_parser(dummy_export, small_recording, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(_args(dummy_export, small_recording, tmp_path, "--repeat", "2", "--render", str(tmp_path / "r")))
    assert e.value.code == 2 and "--render" in capsys.readouterr().err


def test_report_sums_views_dropped_over_the_frames(
    dummy_export, small_recording, tmp_path, monkeypatch, dummy
):
    dummy.report_views_dropped(monkeypatch, itertools.cycle([0, 3]))
    assert main(_args(dummy_export, small_recording, tmp_path, "--split", "synthetic_val")) == EXIT_OK
    report = json.loads((tmp_path / "results.latency.json").read_text())
    per_frame = [f["views_dropped"] for f in report["frames"]]
    assert per_frame == [0, 3] * (len(per_frame) // 2) + [0] * (len(per_frame) % 2)
    assert report["views_dropped"] == {"total": sum(per_frame), "frames_affected": per_frame.count(3)}


def test_dropped_views_are_named_on_stderr_with_the_cap(
    dummy_export, small_recording, tmp_path, monkeypatch, dummy, capsys
):
    dummy.report_views_dropped(monkeypatch, itertools.cycle([2]))
    assert main(_args(dummy_export, small_recording, tmp_path, "--split", "synthetic_val")) == EXIT_OK
    err = capsys.readouterr().err
    assert "perspective-aggregation sampling points in" in err and "max_views_per_point=2" in err


def test_report_counts_no_views_dropped_when_none_were(dummy_export, small_recording, tmp_path, capsys):
    assert main(_args(dummy_export, small_recording, tmp_path, "--split", "synthetic_val")) == EXIT_OK
    report = json.loads((tmp_path / "results.latency.json").read_text())
    assert report["views_dropped"] == {"total": 0, "frames_affected": 0}
    assert "max_views_per_point" not in capsys.readouterr().err


def test_intrinsic_scale_is_applied_and_stated_in_the_report(dummy_export, small_recording, tmp_path):
    extra = ("--split", "synthetic_val", "--max-frames", "1", "--intrinsic-scale", "0.5")
    assert main(_args(dummy_export, small_recording, tmp_path, *extra)) == EXIT_OK
    report = json.loads((tmp_path / "results.latency.json").read_text())
    assert report["input_options"]["intrinsic_scale"] == 0.5
    frame = report["frames"][0]  # full-size images with halved intrinsics: every camera refused
    assert frame["status"] == "degraded"
    assert any("after intrinsic_scale 0.5" in r and "CAM_FRONT" in r for r in frame["reasons"]), frame[
        "reasons"
    ]


def test_input_options_default_to_the_recording_as_given(dummy_export, small_recording, tmp_path):
    extra = ("--split", "synthetic_val", "--max-frames", "1")
    assert main(_args(dummy_export, small_recording, tmp_path, *extra)) == EXIT_OK
    report = json.loads((tmp_path / "results.latency.json").read_text())
    assert report["input_options"] == {
        "decode": "full",
        "intrinsic_scale": 1.0,
        "radar_buckets": True,
        "on_error": "degrade",
    }
    assert report["input_notes"] == [] and report["frames"][0]["status"] == "ok"
