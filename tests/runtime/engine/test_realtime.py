"""RealtimeReplay (sparc.runtime.engine.realtime) on a simulated clock: a fake backend that costs simulated
time per frame, so a run slower than the sensor rate must skip frames, and sparc-run --realtime."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sparc.runtime.apps.report import EXIT_OK
from sparc.runtime.apps.run import main
from sparc.runtime.engine.backends.ort import OrtBackend
from sparc.runtime.engine.manifest import Manifest
from sparc.runtime.engine.realtime import RealtimeConfig, RealtimeReplay, SimulatedClock, latest_stamp_us
from sparc.runtime.engine.scheduler import Runner
from sparc.runtime.engine.status import Status
from sparc.runtime.engine.timing import Timings
from sparc.runtime.errors import RunError
from sparc.runtime.preprocess.memory import MemoryState

STEP_S = 0.5  # the stand-in frames' keyframe period (dummy.make_frames)


class SlowBackend:
    """The stand-in graphs, each decoder call costing `cost_s` of simulated time; records the decoder's
    dt and prev_exists feeds and the frames it ran."""

    def __init__(self, backend: OrtBackend, clock: SimulatedClock, cost_s: float):
        self.inner, self.clock, self.cost_s = backend, clock, cost_s
        self.specs = backend.specs
        self.dts: list[float] = []
        self.carried: list[bool] = []

    def run(self, graph: str, feeds: dict) -> dict:
        if graph == "fusion_decoder":
            self.clock.advance(self.cost_s)
            self.dts.append(float(feeds["dt"][0]))
            self.carried.append(bool(feeds["prev_exists"][0]))
        return self.inner.run(graph, feeds)


def _runner(dummy_export, dummy, backend) -> Runner:
    cfg = Manifest.load(dummy_export).config
    return Runner(
        backend,
        dummy.DummyCamera(cfg),
        dummy.DummyRadar(cfg),
        MemoryState(backend.specs["fusion_decoder"]),
        cfg.class_names,
        timings=Timings(warmup=0),
    )


@pytest.fixture(scope="module")
def ort(dummy_export):
    return OrtBackend(Manifest.load(dummy_export), "fp32", ["cpu"])


def _replay(ort, dummy_export, dummy, frames, cost_s: float, **config):
    """Runs `frames` paced on a simulated clock through a backend costing cost_s per frame."""
    clock = SimulatedClock()
    backend = SlowBackend(ort, clock, cost_s)
    replay = RealtimeReplay(frames, RealtimeConfig(**config), clock)
    dets = []
    for d in _runner(dummy_export, dummy, backend).iter(replay):
        replay.ready(d)
        dets.append(d)
    return replay, backend, dets, clock


def test_a_run_slower_than_the_sensor_rate_skips_frames_and_runs_the_latest(ort, dummy_export, dummy):
    frames = dummy.make_frames("A", 12)
    replay, _, dets, _ = _replay(ort, dummy_export, dummy, frames, cost_s=0.8)
    run = [d.sample_token for d in dets]
    assert len(replay.skipped) > 0 and len(run) + len(replay.skipped) == len(frames)
    assert sorted(run + replay.skipped) == sorted(f.sample_token for f in frames)
    position = {f.sample_token: i for i, f in enumerate(frames)}
    for rec in replay.frames[:-1]:  # the next frame of the recording was not complete when it was handed on
        assert (position[rec.sample_token] + 1) * STEP_S > rec.handed_s


def test_a_slow_run_reports_its_latency_and_every_missed_deadline(ort, dummy_export, dummy):
    replay, _, _, _ = _replay(ort, dummy_export, dummy, dummy.make_frames("A", 12), cost_s=0.8)
    summary = replay.summary()
    assert summary["deadline_ms"] == pytest.approx(STEP_S * 1e3)  # the recording's frame period
    assert all(f.latency_s >= 0.8 - 1e-9 for f in replay.frames)
    assert summary["deadline_misses"] == summary["frames_run"] == len(replay.frames)
    assert summary["end_to_end"]["p50"] >= 800 and summary["skipped"] == len(replay.skipped)


def test_a_run_faster_than_the_sensor_rate_runs_every_frame_at_its_cost(ort, dummy_export, dummy):
    replay, _, dets, clock = _replay(ort, dummy_export, dummy, dummy.make_frames("A", 8), cost_s=0.1)
    assert len(dets) == 8 and not replay.skipped and replay.summary()["deadline_misses"] == 0
    assert [f.latency_s for f in replay.frames] == pytest.approx([0.1] * 8)
    assert clock.now() == pytest.approx(7 * STEP_S + 0.1)  # waited for each frame as recorded


def test_the_memory_dt_of_a_skipping_run_spans_the_skipped_frames(ort, dummy_export, dummy):
    frames = dummy.make_frames("A", 12)
    replay, backend, _, _ = _replay(ort, dummy_export, dummy, frames, cost_s=0.8)
    stamps = [rec.stamp_us for rec in replay.frames]
    assert backend.carried == [False] + [True] * (len(stamps) - 1)
    assert backend.dts[1:] == pytest.approx(list(np.diff(stamps) * 1e-6))
    assert max(backend.dts) > STEP_S  # a skip lengthened dt


def test_a_skipping_run_detects_as_a_run_of_the_frames_it_kept(ort, dummy_export, dummy):
    frames = dummy.make_frames("A", 12)
    _, _, paced, _ = _replay(ort, dummy_export, dummy, frames, cost_s=0.8)
    kept = {d.sample_token for d in paced}
    plain = list(_runner(dummy_export, dummy, ort).iter([f for f in frames if f.sample_token in kept]))
    assert [d.sample_token for d in plain] == [d.sample_token for d in paced]
    for a, b in zip(plain, paced):
        np.testing.assert_array_equal(a.boxes, b.boxes)
        assert a.memory == b.memory


def test_speed_shortens_the_replay_and_its_deadline(ort, dummy_export, dummy):
    replay, _, _, clock = _replay(ort, dummy_export, dummy, dummy.make_frames("A", 8), cost_s=0.05, speed=2.0)
    assert clock.now() == pytest.approx(7 * STEP_S / 2 + 0.05)
    assert replay.summary()["deadline_ms"] == pytest.approx(STEP_S / 2 * 1e3)


def test_a_new_scene_is_due_one_frame_period_after_the_previous_scene(ort, dummy_export, dummy):
    frames = dummy.make_frames("A", 3) + dummy.make_frames("B", 3, start_us=3_600_000_000)  # an hour later
    replay, _, dets, _ = _replay(ort, dummy_export, dummy, frames, cost_s=0.1)
    assert len(dets) == 6 and not replay.skipped
    assert [f.available_s for f in replay.frames] == pytest.approx([i * STEP_S for i in range(6)])


def test_a_frame_is_due_at_its_latest_sensor_stamp(dummy):
    frame = dummy.make_frames("A", 1)[0]
    assert latest_stamp_us(frame) == frame.timestamp_us
    from sparc.runtime.io.frame import RadarSweepRecord

    late = RadarSweepRecord("RADAR_FRONT", "", frame.timestamp_us + 40_000, np.eye(4), np.eye(4), True)
    frame.radars = [late]
    assert latest_stamp_us(frame) == frame.timestamp_us + 40_000


def test_ready_for_a_frame_out_of_order_says_what_to_do(dummy):
    frames = dummy.make_frames("A", 3)
    replay = RealtimeReplay(frames, clock=SimulatedClock())
    next(replay), next(replay)  # two frames in flight

    class Second:
        sample_token = frames[1].sample_token

    with pytest.raises(RunError, match="once per frame, in order"):
        replay.ready(Second())


def test_a_source_error_while_looking_ahead_comes_after_the_frame_before_it(dummy):
    frames = dummy.make_frames("A", 3)

    def source():
        yield frames[0]
        raise OSError("bag truncated")

    replay = RealtimeReplay(source(), clock=SimulatedClock())
    assert next(replay) is frames[0]
    with pytest.raises(OSError, match="bag truncated"):
        next(replay)


def test_detections_of_a_frame_the_replay_did_not_hand_on_are_not_paced(dummy):
    replay = RealtimeReplay(dummy.make_frames("A", 2), clock=SimulatedClock())
    next(replay)

    class Unread:  # a frame the source could not produce has no sample token
        sample_token = ""

    assert replay.ready(Unread()) is None and replay.frames[0].ready_s is None


def test_sparc_run_realtime_adds_latency_rows_and_a_report_block(
    dummy_export, small_recording, tmp_path, capsys
):
    argv = [str(dummy_export), "--data", str(small_recording), "--version", "v1.0-mini"]
    argv += ["--out", str(tmp_path / "results.json"), "--no-progress", "--realtime", "4"]
    assert main([*argv, "--schedule", "sequential"]) == EXIT_OK
    table = capsys.readouterr().out
    assert "end_to_end" in table and "sensor_wait" in table and "realtime x4" in table
    report = json.loads((tmp_path / "results.latency.json").read_text())
    rt = report["realtime"]
    assert rt["speed"] == 4 and rt["frames_run"] + rt["skipped"] == rt["frames_offered"] == 9, rt
    assert len(report["frames"]) == rt["frames_run"] and rt["end_to_end"]["n"] >= 1
    assert all(f["realtime"]["end_to_end_ms"] > 0 for f in report["frames"])


def test_time_going_back_restarts_the_replay_clock_and_resets_the_memory_on_that_frame(
    ort, dummy_export, dummy
):
    frames = dummy.make_frames("A", 5)
    for f in frames[3:]:
        f.timestamp_us -= 2_000_000  # frame 3 is stamped 1.5 s before frame 2
    replay, backend, dets, clock = _replay(ort, dummy_export, dummy, frames, cost_s=0.1)
    assert [d.sample_token for d in dets] == [f.sample_token for f in frames] and not replay.skipped
    assert [r.available_s for r in replay.frames] == pytest.approx([i * STEP_S for i in range(5)])
    assert dets[3].memory == "reset (time went back 1.500 s)" and dets[3].status == Status.DEGRADED
    assert backend.carried == [False, True, True, False, True]
