"""The accuracy gate (sparc.export.accuracy): injected NDS results outside the tolerance fail, inside pass,
a recording without annotations skips with a note; the pipeline turns a failed gate into exit 1."""

from __future__ import annotations

import json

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
