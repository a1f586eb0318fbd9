"""Validation metrics: numbers, row matching of top-k outputs, detection-level agreement."""

import numpy as np

from sparc.export.validate import (
    OutputCheck,
    aligned,
    detection_match,
    format_checks,
    match_rows,
    metrics,
)


def _detections(seed=0, n=20):
    rng = np.random.default_rng(seed)
    boxes = rng.uniform(-40, 40, (n, 9)).astype(np.float32)
    return {"scores": np.sort(rng.random(n).astype(np.float32))[::-1], "labels": rng.integers(0, 10, n),
            "boxes": boxes, "box_valid": np.ones(n, bool)}


def test_metrics_of_known_difference():
    max_abs, max_rel, cos = metrics(np.array([1.0, 2.0, -4.0]), np.array([1.0, 2.5, -4.0]))
    assert max_abs == 0.5 and max_rel == 0.25 and 0.98 < cos < 1.0


def test_match_rows_recovers_a_permutation():
    rng = np.random.default_rng(0)
    key = rng.normal(size=(30, 3))
    perm = rng.permutation(30)
    test = key[perm]
    recovered = match_rows(key, test)
    np.testing.assert_array_equal(test[recovered], key)


def test_reordered_detections_agree_after_matching():
    ref = _detections()
    perm = np.arange(20)
    perm[[3, 4]] = [4, 3]  # two near-equal scores swapped
    test = {k: v[perm] for k, v in ref.items()}
    out, info = _aligned_detections(ref, test)
    assert info["boxes"].agree == 1.0 and info["boxes"].moved == 2
    np.testing.assert_array_equal(out["labels"], ref["labels"])


def _aligned_detections(ref, test):
    mem = {f"new_mem_{n}": np.zeros((5, 3), np.float32) for n in ("ref", "vel", "age", "embed", "pose")}
    return aligned("fusion_decoder", {**ref, **mem}, {**test, **mem}, "fp32")


def test_a_changed_detection_is_not_hidden_by_matching():
    ref = _detections()
    test = {k: v.copy() for k, v in ref.items()}
    test["boxes"][7, :3] += 5.0
    _, info = _aligned_detections(ref, test)
    assert info["boxes"].agree == 19 / 20


def test_detection_match_identical_runs():
    ref = [_detections(s) for s in range(3)]
    d = detection_match(None, ref, ref, "self")
    assert d["matched"] == 1.0 and d["centre_m_max"] == 0.0 and d["passed"]


def test_detection_match_reports_centre_distance():
    ref = [_detections()]
    test = [{k: v.copy() for k, v in ref[0].items()}]
    test[0]["boxes"][:, 0] += 0.5
    d = detection_match(None, ref, test, "shifted")
    assert abs(d["centre_m_mean"] - 0.5) < 1e-5 and not d["passed"]


def test_table_has_one_line_per_output_with_verdict():
    checks = [OutputCheck("g", "a", "src", (2,), 1e-6, 1e-5, 1.0, tol="1e-4"),
              OutputCheck("g", "b", "src", (2,), mismatches=1, tol="exact", passed=False)]
    text = format_checks(checks)
    assert "Validating g [src]" in text and text.count("PASS") == 1 and text.count("FAIL") == 1


def test_only_gating_failures_fail_the_report():
    from sparc.export.validate import Report

    ok = OutputCheck("g", "a", "src", (1,), 0.0, 0.0, 1.0)
    informative = OutputCheck("g", "b", "src", (1,), 1.0, 1.0, 0.5, passed=False, gating=False)
    assert Report(checks=[ok, informative]).passed
    assert not Report(checks=[ok, OutputCheck("g", "c", "src", (1,), passed=False)]).passed
    assert not Report(checks=[ok], detection=[{"passed": False}]).passed
