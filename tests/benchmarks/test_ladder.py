"""The precision ladder of sparc-bench: which rungs are timed, how a failed rung shows, the accuracy columns.

The verdict tests build the export's facts by hand (no export, no worker); the accuracy test reads the
shared reduced run of conftest.py and scores its submission files again with sparc.runtime.eval.metrics."""

from __future__ import annotations

from pathlib import Path

import pytest

from sparc.benchmarks.ladder import FAILED, NOT_EXPORTED, NOT_VALIDATED, verdict
from sparc.benchmarks.matrix import LADDER, build_matrix
from sparc.benchmarks.measure import not_timed
from sparc.benchmarks.prepare import VALIDATED, ExportInfo, failed_precisions
from sparc.benchmarks.report import ladder_table
from sparc.spec import GRAPH_NAMES


def _ov(passed: dict[str, bool]) -> dict:
    """OpenVINO records: every graph passes each precision, except those set False for the decoder."""
    rec = {p: {"passed": True, "worst": "max abs 1e-05", "ms": 1.0} for p in ("fp32", "bf16", "int8")}
    out = {g: {p: dict(r) for p, r in rec.items()} for g in GRAPH_NAMES}
    for p, ok in passed.items():
        out["fusion_decoder"][p] = {"passed": ok, "worst": "scores: rows agreeing 80.0% (min 90%)", "ms": 1.0}
    return out


def _export(precisions, failed=None, ov=None) -> ExportInfo:
    agreement = {
        p: {"matched": 0.99, "detections": 150, "centre_m_p95": 0.03, "passed": True} for p in precisions
    }
    facts = {"validated": True, "openvino": ov if ov is not None else _ov({}), "agreement": agreement}
    return ExportInfo(
        "tiny", Path("x"), Path("c.pt"), VALIDATED, tuple(precisions), (), dict(failed or {}), facts
    )


def _ladder(export: ExportInfo) -> dict[str, str]:
    configs = build_matrix(["tiny"], ["ort", "openvino", "torch-eager"], list(LADDER), ["sequential"])
    return {c.short: verdict(c, export).status for c in configs}


def test_ladder_rows_appear_for_every_exported_precision():
    got = _ladder(_export(("fp32", "int8")))
    timed = {k for k, v in got.items() if v in ("passed", "baseline")}
    assert timed == {
        "ort fp32 sequential",
        "ort int8 sequential",
        "ort best sequential",
        "openvino fp32 sequential",
        "openvino bf16 sequential",
        "openvino int8 sequential",
        "openvino best sequential",
        "torch-eager fp32 sequential",
    }
    assert got["ort fp16 sequential"] == NOT_EXPORTED  # asked for, not in the export: listed, not timed


def test_failed_validation_precision_is_not_timed():
    export = _export(("fp32", "int8"), failed={"fp16": "fp16 detections"}, ov=_ov({"bf16": False}))
    configs = build_matrix(["tiny"], ["ort", "openvino"], list(LADDER), ["sequential"])
    verdicts = {c.short: verdict(c, export) for c in configs}
    failed = {k for k, v in verdicts.items() if v.status == FAILED}
    assert failed == {"ort fp16 sequential", "openvino bf16 sequential"}
    assert not any(verdicts[k].timed for k in failed)
    assert "fusion_decoder" in verdicts["openvino bf16 sequential"].detail  # names the failing graph
    assert verdicts["openvino best sequential"].timed  # best runs what passed, per graph


def test_ladder_table_marks_a_failed_rung_not_timed():
    c = build_matrix(["tiny"], ["ort"], ["fp16"], ["sequential"])[0]
    v = verdict(c, _export(("fp32",), failed={"fp16": "fp16 detections"}))
    doc = {"rows": [], "failed": [not_timed(c, v)], "settings": {"configurations": [c.to_dict()]}}
    line = ladder_table(doc)[2]
    assert line.startswith("| tiny | ort | fp16 | sequential | failed validation: ")
    assert "| not timed |" in line


def test_failed_precisions_are_read_from_sparc_export_verdict_lines():
    stdout = (
        "VALIDATION FAILED: the exported graphs do not reproduce the torch model within tolerance: "
        "fp16 camera_backbone, int8 detections\n"
        "ACCURACY GATE FAILED: ort int8 NDS 0.3000 vs torch fp32 0.3500 (d -0.0500, tolerance 0.02)\n"
    )
    got = failed_precisions(stdout, ("fp32", "fp16", "int8"))
    assert set(got) == {"fp16", "int8"} and "camera_backbone" in got["fp16"]


def test_nds_column_equals_runtime_metrics_on_the_same_results(bench_run):
    from sparc.runtime.eval.metrics import evaluate, load_ground_truth

    doc = bench_run["doc"]
    assert bench_run["proc"].returncode == 0, bench_run["proc"].stderr[-3000:]
    section = doc["accuracy"]
    assert section["labelled"] and "sparc.runtime.eval.metrics" in section["scorers"]["detection"]
    gt = load_ground_truth(section["recording"], "v1.0-mini", split=section["split"])
    for row in doc["rows"]:
        acc = row["accuracy"]
        m = evaluate(acc["results"], gt)
        assert (acc["NDS"], acc["mAP"]) == pytest.approx((m.nds, m.mean_ap), abs=1e-12), row["label"]


def test_a_rung_the_export_could_not_check_is_not_validated_not_failed():
    ov = _ov({})
    for g in GRAPH_NAMES:
        ov[g]["bf16"] = {"passed": None, "worst": "not validated: no native bf16", "ms": None}
    (c,) = [c for c in build_matrix(["tiny"], ["openvino"], ["bf16"], ["sequential"])]
    v = verdict(c, _export(("fp32",), ov=ov))
    assert v.status == NOT_VALIDATED and "no native bf16" in v.detail
