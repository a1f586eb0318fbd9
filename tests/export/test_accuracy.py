"""The accuracy gate (sparc.export.accuracy): injected NDS results outside the tolerance fail, inside pass,
a recording without annotations skips with a note; the pipeline turns a failed gate into exit 1."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sparc.export import accuracy as A


def _m(nds: float, mAP: float = 0.3) -> dict:
    return {"NDS": nds, "mAP": mAP, "per_class_AP": {"car": mAP, "bus": 0.0}, "tp_errors": {"trans_err": 0.2}}


def _fake(values: dict):
    def measure(export_dir, checkpoint, dataroot, version, split, max_frames, runs, log):
        assert runs[0] == A.REFERENCE
        return (
            {r: _m(values[r[1]] if r != A.REFERENCE else values["ref"]) for r in runs},
            {},
            {
                "split": split or "all scenes",
                "frames": 4,
                "samples": 4,
                "gt_boxes": 10,
            },
        )

    return measure


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    from sparc.synth import make_recording

    root = tmp_path_factory.mktemp("acc-rec")
    make_recording(root, scenes=1, frames=3, seed=1)
    return str(root)


def _run(rec, values, precisions=("fp32", "fp16")):
    return A.run_accuracy(
        "unused", "unused.pt", rec, "v1.0-mini", precisions, log=lambda m: None, measure_fn=_fake(values)
    )


def test_outside_tolerance_fails_and_says_why(rec):
    rep = _run(rec, {"ref": 0.50, "fp32": 0.50, "fp16": 0.485})
    assert not rep.passed and [r["precision"] for r in rep.failed] == ["fp16"]
    text = A.format_accuracy(rep)
    assert "ACCURACY GATE FAILED" in text and "ort fp16 NDS 0.4850 vs torch fp32 0.5000" in text
    assert "tolerance 0.01" in text and rep.split == "synthetic_val"  # the recording's val split
    assert rep.to_dict()["passed"] is False


def test_inside_tolerance_passes(rec):
    rep = _run(rec, {"ref": 0.50, "fp32": 0.5, "fp16": 0.4905})
    assert rep.passed
    assert "accuracy gate PASSED" in A.format_accuracy(rep)
    details = A.format_accuracy_details(rep)
    assert "car" in details and "trans_err" in details


def test_bf16_int8_tolerance_is_002():
    rows = A.judge({A.REFERENCE: _m(0.5), ("ort", "int8"): _m(0.485), ("ort", "bf16"): _m(0.475)})
    verdict = {r["precision"]: r["passed"] for r in rows if r["gating"]}
    assert verdict == {"int8": True, "bf16": False}
    # OpenVINO rows are reported, not gating
    rows = A.judge({A.REFERENCE: _m(0.5), ("openvino", "bf16"): _m(0.3)})
    assert not rows[1]["gating"] and not rows[1]["passed"]


def test_no_annotations_skips_with_note(tmp_path, rec):
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(rec, bare)
    (bare / "v1.0-mini" / "sample_annotation.json").write_text("[]")
    rep = _run(str(bare), {"ref": 0.5, "fp32": 0.0, "fp16": 0.0})
    assert rep.passed and rep.skipped.startswith("accuracy: skipped")
    assert A.format_accuracy(rep).count("\n") == 0  # one line
    assert rep.to_dict() == {"skipped": rep.skipped}


def test_pipeline_fails_export_on_gate(tmp_path, rec, monkeypatch):
    """The pipeline's step: a failing gate discards the export (exit 1), the manifest is not kept."""
    from sparc.export import pipeline

    opts = pipeline.ExportOptions(checkpoint="x.pt", out_dir=str(tmp_path / "e"), validate_data=rec)
    opts.precisions = ("fp32", "fp16")
    tmp = tmp_path / "partial"
    tmp.mkdir()
    (tmp / "manifest.json").write_text(json.dumps({}))
    real = A.run_accuracy
    monkeypatch.setattr(
        A,
        "run_accuracy",
        lambda *a, **k: real(*a, **{**k, "measure_fn": _fake({"ref": 0.5, "fp32": 0.5, "fp16": 0.3})}),
    )
    lines: list[str] = []
    acc = pipeline._accuracy(opts, tmp, lines.append)
    assert not acc.passed
    assert any("ACCURACY GATE FAILED" in line for line in lines)
    assert "Accuracy per class" in (tmp / pipeline.REPORT_NAME).read_text()


def _row(token: str, x: float, score: float, name: str = "car") -> dict:
    return {
        "sample_token": token,
        "translation": [x, 0.0, 0.0],
        "detection_name": name,
        "detection_score": score,
    }


def test_box_match_counts_torch_boxes_above_the_score_only():
    ref = {"s": [_row("s", 0, 0.9), _row("s", 10, 0.8), _row("s", 20, 0.2)]}
    test = {"s": [_row("s", 0.3, 0.85), _row("s", 10, 0.7, "truck")]}
    # the 0.2 box is not counted; the truck is another class: 1 of 2 matched
    assert A.box_match(ref, test) == {"matched": 0.5, "boxes": 2}


def test_box_match_needs_the_centre_within_the_radius():
    ref = {"s": [_row("s", 0, 0.9)]}
    assert A.box_match(ref, {"s": [_row("s", 0.6, 0.9)]})["matched"] == 0.0
    assert A.box_match(ref, {"s": [_row("s", 0.4, 0.9)]})["matched"] == 1.0


def test_reduced_precision_on_fewer_frames_passes_marked_limited():
    metrics = {A.REFERENCE: _m(0.5), ("ort", "fp32"): _m(0.5), ("ort", "int8"): _m(0.5)}
    rows = {r["precision"]: r for r in A.judge(metrics, frames=40, min_frames=100) if r["gating"]}
    assert rows["fp32"]["passed"] and not rows["fp32"]["limited"]  # FP32: its tolerance alone
    assert rows["int8"]["passed"] and "judged on 40 frames, below the 100" in rows["int8"]["limited"]


def test_short_split_verdict_and_manifest_say_the_frames_judged_on(rec):
    rep = _run(rec, {"ref": 0.50, "fp32": 0.5, "fp16": 0.5})  # the fake measures 4 frames
    assert rep.passed and rep.min_frames == A.GATE_FRAMES
    verdict = A.format_accuracy_verdict(rep)
    assert "LIMITED: judged on 4 frames, below the 100" in verdict and "ort fp16" in verdict
    assert rep.to_dict()["limited"] == rep.limited != ""


def test_reduced_precision_with_too_few_boxes_matched_fails():
    m = {**_m(0.5), "box_match": {"matched": 0.9, "boxes": 50}}
    rows = A.judge({A.REFERENCE: _m(0.5), ("ort", "int8"): m}, frames=100, min_frames=100)
    assert not rows[1]["passed"] and "90.0% of 50 torch boxes" in rows[1]["why"]


def test_int8_tolerance_override_applies():
    rows = A.judge({A.REFERENCE: _m(0.5), ("ort", "int8"): _m(0.485)}, tolerances={"int8": 0.01})
    assert not rows[1]["passed"] and rows[1]["tolerance"] == 0.01


def test_dnds_interval_of_identical_runs_is_zero_and_of_a_worse_run_below():
    from sparc.runtime.eval import metrics as M

    rows = [
        {
            "velocity": [0.0, 0.0],
            "rotation": [1, 0, 0, 0],
            "attribute_name": "",
            "size": [2, 4, 1.5],
            "detection_name": "car",
            "detection_score": 0.0,
            "translation": [x, 0.0, 0.0],
        }
        for x in (5, 15)
    ]
    tokens = [f"s{i}" for i in range(6)]
    gt = M.GroundTruth(
        tokens,
        {t: M.Boxes.from_rows(rows) for t in tokens},
        {t: np.zeros(2) for t in tokens},
        {t: [] for t in tokens},
        12,
    )
    good = {t: [{**r, "sample_token": t, "detection_score": 0.9} for r in rows] for t in tokens}
    bad = {t: [{**good[t][0], "translation": [5.0 + 0.8 * (i % 2), 0.0, 0.0]}] for i, t in enumerate(tokens)}
    ref = M.class_matches(good, gt)
    assert A.dnds_interval(ref, ref, len(tokens)) == [0.0, 0.0]
    low, high = A.dnds_interval(ref, M.class_matches(bad, gt), len(tokens))
    assert low <= high < 0
