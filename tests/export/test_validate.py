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
from sparc.spec import GRAPH_NAMES


def _detections(seed=0, n=20):
    rng = np.random.default_rng(seed)
    boxes = rng.uniform(-40, 40, (n, 9)).astype(np.float32)
    return {
        "scores": np.sort(rng.random(n).astype(np.float32))[::-1],
        "labels": rng.integers(0, 10, n),
        "boxes": boxes,
        "box_valid": np.ones(n, bool),
    }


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


def _with_score_deltas(ref: dict, deltas: np.ndarray) -> dict:
    test = {k: v.copy() for k, v in ref.items()}
    test["scores"] = ref["scores"] + deltas.astype(np.float32)
    return test


def test_one_outlying_score_does_not_fail_the_detection_gate():
    ref = _detections(n=200)
    deltas = np.full(200, 0.001)
    deltas[17] = 0.1  # one query took another memory slot
    d = detection_match(None, [ref], [_with_score_deltas(ref, deltas)], "outlier")
    assert d["passed"] and abs(d["score_delta_max"] - 0.1) < 1e-5 and d["score_delta_p99"] < 0.02


def test_scores_off_on_more_than_one_percent_of_detections_fail_the_detection_gate():
    ref = _detections(n=200)
    deltas = np.full(200, 0.001)
    deltas[::40] = 0.05  # 5 of 200
    d = detection_match(None, [ref], [_with_score_deltas(ref, deltas)], "drift")
    assert not d["passed"] and d["score_delta_p99"] > 0.02


def test_the_summary_names_the_detection_criterion_that_failed():
    from sparc.export.validate import format_summary

    report = _report(decoder_ok=False)
    report.detection[0]["score_delta_p99"] = 0.05
    row = next(line for line in format_summary(report, "fp32").splitlines() if "fusion_decoder" in line)
    assert "detections: score delta p99 0.05" in row and "FAIL" in row


def test_table_has_one_line_per_output_with_verdict():
    checks = [
        OutputCheck("g", "a", "src", (2,), 1e-6, 1e-5, 1.0, tol="1e-4"),
        OutputCheck("g", "b", "src", (2,), mismatches=1, tol="exact", passed=False),
    ]
    text = format_checks(checks)
    assert "Validating g [src]" in text and text.count("PASS") == 1 and text.count("FAIL") == 1


def test_only_gating_failures_fail_the_report():
    from sparc.export.validate import Report

    ok = OutputCheck("g", "a", "src", (1,), 0.0, 0.0, 1.0)
    informative = OutputCheck("g", "b", "src", (1,), 1.0, 1.0, 0.5, passed=False, gating=False)
    assert Report(checks=[ok, informative]).passed
    assert not Report(checks=[ok, OutputCheck("g", "c", "src", (1,), passed=False)]).passed
    assert not Report(checks=[ok], detection=[{"passed": False}]).passed


def test_relative_error_skips_references_near_zero_of_the_tensor_scale():
    ref = np.array([10.0, 1e-6, 2.0])  # 1e-6 <= 1e-3 * 10: near zero, no ratio taken there
    _, max_rel, _ = metrics(ref, np.array([10.0, 1e-4, 2.2]))
    assert abs(max_rel - 0.1) < 1e-12


def test_relative_error_counts_small_references_above_the_threshold():
    ref = np.array([1.0, 0.002])  # 0.002 > 1e-3 * 1: judged relatively
    _, max_rel, _ = metrics(ref, np.array([1.0, 0.003]))
    assert abs(max_rel - 0.5) < 1e-9


def test_relative_error_of_an_all_zero_reference_is_zero():
    assert metrics(np.zeros(3), np.full(3, 1e-7))[1] == 0.0


def _report(decoder_ok=True):
    from sparc.export.validate import Report

    checks = []
    for graph, outs in (
        ("camera_backbone", ("img_feats_s16", "img_feats_s32")),
        ("radar_encoder", ("radar_feats",)),
        ("fusion_decoder", ("scores", "boxes", "new_mem_embed")),
    ):
        for i, out in enumerate(outs):
            checks.append(
                OutputCheck(
                    graph,
                    out,
                    "same inputs",
                    (2,),
                    1e-6 * (i + 1),
                    1e-5,
                    1.0,
                    tol="1e-4",
                    precision="fp32",
                    score=0.01 * (i + 1),
                    worst=f"max abs {i + 1}e-06",
                )
            )
        checks.append(
            OutputCheck(
                graph,
                outs[0],
                "chain",
                (2,),
                1.0,
                1.0,
                0.5,
                passed=False,
                gating=False,
                precision="fp32",
                score=3.0,
                worst="max abs 1",
            )
        )
    det = {
        "source": "chain",
        "detections": 40,
        "matched": 0.975,
        "centre_m_p95": 0.012,
        "score_delta_p99": 0.003,
        "score_delta_max": 0.004,
        "passed": decoder_ok,
        "gating": True,
        "precision": "fp32",
    }
    return Report(checks=checks, detection=[det])


def test_summary_has_one_row_per_graph():
    from sparc.export.validate import format_summary

    lines = format_summary(_report(), "fp32").splitlines()
    for graph in GRAPH_NAMES:
        assert sum(line.lstrip().startswith(graph) for line in lines) == 1


def test_summary_shows_the_worst_gating_metric_and_the_detection_agreement():
    from sparc.export.validate import format_summary

    row = next(line for line in format_summary(_report(), "fp32").splitlines() if "fusion_decoder" in line)
    assert "new_mem_embed: max abs 3e-06" in row and "PASS" in row
    assert "97.5% (40)" in row and "0.012 m" in row and "0.003" in row


def test_summary_has_no_per_output_rows():
    from sparc.export.validate import format_summary

    text = format_summary(_report(), "fp32")
    assert "Validating" not in text and "img_feats_s16" not in text and "(not gating)" not in text


def test_a_failed_detection_gate_fails_the_decoder_row_and_the_verdict():
    from sparc.export.validate import format_summary, format_verdict

    report = _report(decoder_ok=False)
    row = next(line for line in format_summary(report, "fp32").splitlines() if "fusion_decoder" in line)
    assert "FAIL" in row
    assert format_verdict(report, ["fp32"]).startswith(
        "VALIDATION FAILED"
    ) and "fp32 detections" in format_verdict(report, ["fp32"])


def test_verdict_line_of_a_passing_report():
    from sparc.export.validate import format_verdict

    assert format_verdict(_report(), ["fp32"]).startswith("validation PASSED")


def test_row_details_reach_the_console_only_when_verbose(tmp_path):
    from sparc.export.options import ExportOptions, detail_logger

    for verbose in (False, True):
        opts, printed = ExportOptions(checkpoint="c", out_dir=str(tmp_path), verbose=verbose), []
        detail_logger(opts, printed.append)("Validating g [src]")
        assert opts.details == ["Validating g [src]"] and printed == (
            ["Validating g [src]"] if verbose else []
        )


def _identity_file(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        [helper.make_node("Identity", ["x"], ["y"])],
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [2])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [2])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    onnx.save(model, tmp_path / "g.onnx")
    return model, tmp_path / "g.onnx"


def _spy_factory(monkeypatch):
    from sparc.runtime.engine.backends import ort_sessions

    calls, real = [], ort_sessions.create_session
    monkeypatch.setattr(ort_sessions, "create_session", lambda *a, **k: calls.append((a, k)) or real(*a, **k))
    return calls


def test_validation_sessions_come_from_the_runtime_session_factory(tmp_path, monkeypatch):
    from sparc.export.validate import ort_runner

    calls = _spy_factory(monkeypatch)
    _, path = _identity_file(tmp_path)
    out = ort_runner({"g": str(path)})("g", {"x": np.ones(2, np.float32)})
    assert len(calls) == 1 and calls[0][0][0] == str(path)
    np.testing.assert_array_equal(out["y"], np.ones(2, np.float32))


def test_fp16_pass_sessions_come_from_the_runtime_session_factory(tmp_path, monkeypatch):
    from sparc.export import fp16

    calls = _spy_factory(monkeypatch)
    model, _ = _identity_file(tmp_path)
    fp16._session(model)
    assert len(calls) == 1 and calls[0][0][0] is model


def test_validation_and_fp16_measurement_sessions_keep_no_memory_between_runs(tmp_path, monkeypatch):
    from sparc.export import fp16
    from sparc.export.validate import ort_runner

    calls = _spy_factory(monkeypatch)
    model, path = _identity_file(tmp_path)
    ort_runner({"g": str(path)})("g", {"x": np.ones(2, np.float32)})
    fp16._session(model)
    assert [(k["arena"], k["memory_pattern"]) for _, k in calls] == [(False, False), (False, False)]


def _ort_report(detections_ok=True):
    from sparc.export.validate import ORT_SOURCE, Report

    src = f"{ORT_SOURCE} int8 chain vs torch fp32 chain"
    checks = [
        OutputCheck("camera_backbone", "img_feats_s16", src, (1,), precision="int8", score=0.2, worst="a"),
        OutputCheck(
            "radar_encoder", "radar_feats", src, (1,), passed=False, precision="int8", score=2.0, worst="b"
        ),
        OutputCheck("fusion_decoder", "scores", src, (1,), precision="int8", score=0.1, worst="c"),
        OutputCheck("fusion_decoder", "boxes", "torch fp16 autocast", (1,), passed=False, precision="int8"),
    ]
    det = {"source": src, "passed": detections_ok, "gating": True, "precision": "int8"}
    times = {"camera_backbone": [900.0, 300.0, 310.0], "radar_encoder": [9.0, 4.0], "fusion_decoder": [400.0]}
    return Report(checks=checks, detection=[det], timings={"int8": times})


def test_ort_records_time_each_graph_after_its_first_call():
    from sparc.export.validate import ort_records

    recs = ort_records(_ort_report())
    assert recs["camera_backbone"]["int8"] == {"passed": True, "ms": 305.0, "worst": "img_feats_s16: a"}
    assert recs["radar_encoder"]["int8"]["ms"] == 4.0 and recs["fusion_decoder"]["int8"]["ms"] == 400.0


def test_ort_records_fail_a_graph_by_its_own_onnxruntime_rows():
    from sparc.export.validate import ort_records

    recs = ort_records(_ort_report())
    assert not recs["radar_encoder"]["int8"]["passed"]
    assert recs["fusion_decoder"]["int8"]["passed"]  # the torch row is not an ONNX Runtime row


def test_ort_records_fail_every_graph_when_the_chain_detections_fail():
    from sparc.export.validate import ort_records

    recs = ort_records(_ort_report(detections_ok=False))
    assert not any(r["int8"]["passed"] for r in recs.values())


def _replaced(ref: dict, row: int, score: float) -> dict:
    """`ref` with one detection swapped for another query (another label and centre) at `score`."""
    test = {k: v.copy() for k, v in ref.items()}
    test["labels"][row] = (ref["labels"][row] + 1) % 10
    test["boxes"][row, :3] += 20.0
    test["scores"][row] = score
    return test


def test_a_near_tie_at_the_top_k_cut_is_compared_as_a_set():
    ref = _detections(n=100)
    test = _replaced(ref, 99, ref["scores"][99] + 1e-6)  # the last kept row traded for a near-tie
    d = detection_match(None, [ref], [test], "cut", judge="fp32")
    assert d["passed"] and d["excused"] == 1 and d["matched"] == 1.0


def test_a_detection_lost_away_from_the_cut_fails_the_fp32_gate():
    ref = _detections(n=50)  # one of 50 lost: more than the 1% the gate allows
    test = _replaced(ref, 10, ref["scores"][10])
    d = detection_match(None, [ref], [test], "lost", judge="fp32")
    assert not d["passed"] and d["excused"] == 0 and d["matched"] < 0.99


def test_a_row_away_from_the_cut_is_not_excused_by_a_near_tie_of_the_other_run():
    ref = _detections(n=50)
    test = _replaced(ref, 10, ref["scores"][49])  # the lost row's replacement sits at the cut
    d = detection_match(None, [ref], [test], "lost", judge="fp32")
    assert not d["passed"] and d["excused"] == 0


def test_fp32_same_input_gate_is_tighter_than_the_chain_gate():
    ref = _detections(n=100)
    test = {k: v.copy() for k, v in ref.items()}
    test["boxes"][:, 0] += 0.01  # every centre 1 cm off: within a chain's gate, not FP32 rounding
    assert detection_match(None, [ref], [test], "chain", precision="fp32")["passed"]
    assert not detection_match(None, [ref], [test], "same inputs", judge="fp32")["passed"]


def test_non_finite_detections_fail_the_gate():
    ref = _detections(n=100)
    test = {k: v.copy() for k, v in ref.items()}
    test["scores"][50] = np.nan
    assert not detection_match(None, [ref], [test], "nan", judge="fp32")["passed"]


def test_a_precision_fails_by_its_own_checks_only():
    report = _report()
    report.checks.append(
        OutputCheck("camera_backbone", "img_feats_s16", "x", (2,), passed=False, precision="fp16")
    )
    assert report.precision_passed("fp32") and not report.precision_passed("fp16")


def test_failure_reason_names_the_failed_output():
    from sparc.export.summary import failure_reason

    report = _report()
    report.checks.append(
        OutputCheck(
            "camera_backbone", "img_feats_s16", "x", (2,), passed=False, precision="fp16", worst="cosine 0.99"
        )
    )
    assert failure_reason(report, "fp16") == "camera_backbone img_feats_s16: cosine 0.99"
    assert failure_reason(report, "fp32") == ""


def test_ort_records_judge_a_graph_with_only_diagnostic_rows_by_the_chain():
    from dataclasses import replace

    from sparc.export.validate import ort_records

    report = _ort_report()
    report.checks = [
        replace(c, gating=False, passed=False) if c.graph == "camera_backbone" else c for c in report.checks
    ]
    assert ort_records(report)["camera_backbone"]["int8"]["passed"]
    report.detection[0]["passed"] = False
    assert not ort_records(report)["camera_backbone"]["int8"]["passed"]


def _near_tied(n=100) -> dict:
    """Detections whose scores all lie within 0.005 of each other (a seeded random-init model's)."""
    ref = _detections(n=n)
    ref["scores"] = (0.02 + 0.005 * np.linspace(1, 0, n)).astype(np.float32)
    return ref


def test_near_ties_kept_instead_of_neighbours_are_not_moved_boxes():
    ref = _near_tied()
    test = {k: v.copy() for k, v in ref.items()}
    test["boxes"][::10, 0] += 0.6  # 10 of 100 rows another query 0.6 m away, as near-tied
    d = detection_match(None, [ref], [test], "near ties", precision="fp16")
    assert d["passed"] and d["excused"] == 10 and d["centre_m_p95"] == 0.0


def test_boxes_moved_away_from_the_cut_still_fail_the_gate():
    ref = _detections(n=100)
    test = {k: v.copy() for k, v in ref.items()}
    test["boxes"][:10, 0] += 0.6  # the 10 best-scoring boxes moved
    d = detection_match(None, [ref], [test], "moved", precision="fp16")
    assert not d["passed"] and d["excused"] == 0 and d["centre_m_max"] > 0.5


def test_a_graph_with_no_gating_output_reads_info_with_onnx_runtimes_worst_row():
    from sparc.export.validate import OutputCheck, Report, format_summary

    def check(source, max_abs, score):
        return OutputCheck(
            "radar_encoder",
            "radar_feats",
            source,
            (2,),
            max_abs,
            precision="fp16",
            gating=False,
            score=score,
            worst=f"max abs {max_abs:g}",
            passed=score <= 1,
        )

    report = Report(
        checks=[
            check("onnxruntime fp16 chain vs torch fp32 chain", 0.007, 0.1),
            check("torch fp16 autocast chain vs torch fp32 chain", 2.39, 34.0),
        ]
    )
    row = next(line for line in format_summary(report, "fp16").splitlines() if "radar_encoder" in line)
    assert "max abs 0.007" in row and "info" in row and "PASS" not in row
