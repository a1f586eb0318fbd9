"""`auto`'s choice from measured thread scaling (`choose_schedule`), on planted timings: the schedule for
each objective, the threads it runs with, and the reason with the numbers."""

from __future__ import annotations

import pytest

from sparc.runtime.engine.schedules import (
    MIN_GAIN,
    Objective,
    Scaling,
    Schedule,
    choose_schedule,
    objective_of,
)

CAM, RAD, DEC = "camera_backbone", "radar_encoder", "fusion_decoder"
# 2 cores. Every graph scales well: 2 threads nearly halve the time (AVX2 EPYC-like, ms).
SCALES = {CAM: Scaling(1100.0, 560.0, 2), RAD: Scaling(60.0, 40.0, 2), DEC: Scaling(700.0, 390.0, 2)}
# No graph gains from a second thread: one branch per core beats them in turn.
FLAT = {CAM: Scaling(600.0, 590.0, 2), RAD: Scaling(500.0, 495.0, 2), DEC: Scaling(300.0, 290.0, 2)}


def test_scaling_reproduces_both_measured_times():
    s = Scaling(1000.0, 600.0, 4)
    assert s.at(1) == pytest.approx(1000.0) and s.at(4) == pytest.approx(600.0)


def test_scaling_between_the_measured_points_follows_amdahl():
    s = Scaling(1000.0, 600.0, 4)  # serial fraction 7/15
    assert s.at(2) == pytest.approx(1000.0 * (7 / 15 + (8 / 15) / 2))


def test_well_scaling_graphs_run_sequential_for_latency():
    choice = choose_schedule(SCALES, 2, Objective.LATENCY)
    assert choice.schedule == Schedule.SEQUENTIAL
    assert choice.intra == {CAM: 2, RAD: 2, DEC: 2}


def test_graphs_that_do_not_scale_run_concurrent_on_split_cores():
    choice = choose_schedule(FLAT, 2, Objective.LATENCY)
    assert choice.schedule == Schedule.CONCURRENT
    assert choice.intra == {CAM: 1, RAD: 1, DEC: 2}
    assert choice.estimates["concurrent"] == pytest.approx(600.0 + 290.0)


def test_concurrent_needs_the_minimum_gain_over_sequential():
    # concurrent estimated 3% faster than sequential: within the noise, sequential stays
    near = {CAM: Scaling(600.0, 300.0, 2), RAD: Scaling(590.0, 310.0, 2), DEC: Scaling(100.0, 50.0, 2)}
    choice = choose_schedule(near, 2, Objective.LATENCY)
    assert choice.estimates["concurrent"] > choice.estimates["sequential"] * (1 - MIN_GAIN)
    assert choice.schedule == Schedule.SEQUENTIAL


def test_latency_never_chooses_pipelined():
    for scales in (SCALES, FLAT):
        assert choose_schedule(scales, 2, Objective.LATENCY).schedule != Schedule.PIPELINED


def test_throughput_pipelines_where_inference_leaves_cores_idle():
    choice = choose_schedule(FLAT, 2, Objective.THROUGHPUT)
    assert choice.schedule == Schedule.PIPELINED and choice.intra == {CAM: 1, RAD: 1, DEC: 2}


def test_throughput_with_perfect_scaling_does_not_pipeline():
    perfect = {g: Scaling(2 * s.many, s.many, 2) for g, s in SCALES.items()}
    assert choose_schedule(perfect, 2, Objective.THROUGHPUT).schedule == Schedule.SEQUENTIAL


def test_one_core_runs_sequential():
    one = {g: Scaling(s.one, s.one, 1) for g, s in FLAT.items()}
    assert choose_schedule(one, 1, Objective.THROUGHPUT).schedule == Schedule.SEQUENTIAL


def test_the_reason_gives_the_objective_and_the_estimates():
    d = choose_schedule(FLAT, 2, "latency").to_dict()
    assert d["reason"].startswith("concurrent: objective latency")
    assert "sequential 1375.0 ms" in d["reason"] and "concurrent (camera=1, radar=1) 890.0 ms" in d["reason"]
    assert d["scaling"][CAM] == {"ms_1": 600.0, "ms_2": 590.0, "efficiency": 0.51}


def test_an_unknown_objective_names_the_choices():
    with pytest.raises(ValueError, match="latency"):
        objective_of("fastest")
