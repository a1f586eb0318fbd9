"""`--precision best` across runners (`backends/choice.py`) on planted timings: the fastest passing
(runner, precision) per graph, fp32 kept within a runner's noise margin, failed or fp16 ORT records
left out, and times measured now replacing the export's."""

from __future__ import annotations

import pytest

from sparc.runtime.engine.backends.base import BEST_MARGIN
from sparc.runtime.engine.backends.choice import (
    OPENVINO,
    ORT,
    RUNNERS,
    WARMUP,
    Candidate,
    best_plan,
    candidates,
    choose,
    retimed,
)


@pytest.fixture(autouse=True)
def _native_bf16(monkeypatch):
    """The planted records are judged as on a CPU with native bf16, whatever this one has."""
    monkeypatch.setattr("sparc.runtime.engine.backends.base.native_bf16", lambda: True)


def _rec(passed, ms):
    return {"passed": passed, "ms": ms, "worst": "x: y"}


class _Manifest:
    """The fields `candidates` reads: records per runner, precisions, no buckets or INT8 decisions."""

    def __init__(self, records, precisions=("fp32", "fp16", "int8")):
        self.records, self.precisions, self.data = records, list(precisions), {"validation": {}}

    def backend_validation(self, runner):
        return self.records.get(runner, {})

    def radar_buckets(self, precision):
        return ()


RECORDS = {
    ORT: {
        "camera_backbone": {"fp32": _rec(True, 549.0), "int8": _rec(True, 330.0), "fp16": _rec(True, 1.0)},
        "radar_encoder": {"fp32": _rec(True, 40.0)},
        "fusion_decoder": {"fp32": _rec(True, 390.0)},
    },
    OPENVINO: {
        "camera_backbone": {"fp32": _rec(True, 716.0), "bf16": _rec(True, 700.0)},
        "radar_encoder": {"fp32": _rec(True, 20.0)},
        "fusion_decoder": {"fp32": _rec(False, 230.0)},  # failed validation: never a candidate
    },
}


def test_best_takes_the_fastest_runner_per_graph():
    plan = best_plan(_Manifest(RECORDS), RUNNERS[OPENVINO])
    got = {g: (s["runner"], s["precision"]) for g, s in plan.items()}
    assert got == {
        "camera_backbone": (ORT, "int8"),
        "radar_encoder": (OPENVINO, "fp32"),
        "fusion_decoder": (ORT, "fp32"),
    }


def test_backend_ort_never_picks_openvino():
    plan = best_plan(_Manifest(RECORDS), RUNNERS[ORT])
    assert {s["runner"] for s in plan.values()} == {ORT}


def test_the_choice_is_never_slower_than_any_runners_fp32():
    for graph in RECORDS[ORT]:
        cands = candidates(_Manifest(RECORDS), graph, RUNNERS[OPENVINO])
        assert choose(cands).ms <= min(c.ms for c in cands if c.precision == "fp32")


def test_fp32_is_kept_within_a_runners_margin():
    near = 100.0 * (1.0 - BEST_MARGIN / 2)
    cands = [Candidate(OPENVINO, "fp32", 100.0), Candidate(OPENVINO, "bf16", near)]
    assert choose(cands).precision == "fp32"


def test_ort_fp16_and_failed_records_are_not_candidates():
    got = {
        (c.runner, c.precision) for c in candidates(_Manifest(RECORDS), "camera_backbone", RUNNERS[OPENVINO])
    }
    assert (ORT, "fp16") not in got
    got = {
        (c.runner, c.precision) for c in candidates(_Manifest(RECORDS), "fusion_decoder", RUNNERS[OPENVINO])
    }
    assert got == {(ORT, "fp32")}


def test_times_measured_now_replace_the_exports():
    cands = candidates(_Manifest(RECORDS), "radar_encoder", RUNNERS[OPENVINO])
    now = retimed(cands, lambda c: 90.0 if c.runner == OPENVINO else 30.0)
    assert choose(now) == Candidate(ORT, "fp32", 30.0, WARMUP)


def test_a_candidate_that_cannot_be_timed_keeps_the_export_time():
    cands = candidates(_Manifest(RECORDS), "radar_encoder", RUNNERS[OPENVINO])
    assert retimed(cands, lambda c: None) == cands


def test_the_plan_says_what_was_timed():
    step = best_plan(_Manifest(RECORDS), RUNNERS[OPENVINO])["camera_backbone"]
    assert "ort/int8 330.0" in step["reason"] and "openvino/fp32 716.0" in step["reason"]
    assert {c["precision"] for c in step["candidates"]} == {"fp32", "int8", "bf16"}


def test_a_graph_without_passing_records_has_no_plan():
    assert best_plan(_Manifest({}), RUNNERS[OPENVINO])["fusion_decoder"] is None


def test_bf16_is_not_a_candidate_on_a_cpu_without_native_bf16(monkeypatch):
    monkeypatch.setattr("sparc.runtime.engine.backends.base.native_bf16", lambda: False)
    got = {c.precision for c in candidates(_Manifest(RECORDS), "camera_backbone", RUNNERS[OPENVINO])}
    assert got == {"fp32", "int8"}
