"""The library API: `Detector` gives sparc-run's boxes under every schedule, from recorded or live
frames; errors are typed; bad input degrades a frame and names the sensor."""

from __future__ import annotations

import copy
import json
import logging

import cv2
import numpy as np
import pytest

from sparc.errors import SparcError
from sparc.runtime import Detector, Frame, open_recording
from sparc.runtime.apps.report import EXIT_OK
from sparc.runtime.apps.run import main
from sparc.runtime.engine.manifest import ManifestError
from sparc.runtime.engine.schedules import SCHEDULES
from sparc.runtime.engine.status import Status
from sparc.runtime.errors import RecordingError, RunError, SparcRuntimeError
from sparc.runtime.io.frame import CameraArrays, SweepArrays
from sparc.runtime.io.pcd import read_nuscenes_radar_pcd

SPLIT = "synthetic_val"


def _recording(det, rec, **kw):
    return open_recording(rec, "v1.0-mini", config=det, split=SPLIT, **kw)


@pytest.fixture(scope="module")
def cli_results(tiny_export, small_recording, tmp_path_factory):
    """sparc-run's submission text per schedule on the validation split."""
    out = {}
    for schedule in SCHEDULES:
        path = tmp_path_factory.mktemp(f"cli_{schedule}") / "results.json"
        assert (
            main(
                [
                    str(tiny_export),
                    "--data",
                    str(small_recording),
                    "--split",
                    SPLIT,
                    "--schedule",
                    schedule,
                    "--out",
                    str(path),
                    "--no-progress",
                ]
            )
            == EXIT_OK
        )
        out[schedule] = json.loads(path.read_text())["results"]
    return out


def _dumped(results: dict[str, list[dict]]) -> dict[str, str]:
    """Per sample, the boxes as the results file serialises them (byte comparison)."""
    return {token: json.dumps(boxes, allow_nan=False) for token, boxes in results.items()}


@pytest.mark.parametrize("schedule", [s.value for s in SCHEDULES])
def test_run_gives_the_boxes_sparc_run_writes(schedule, cli_results, tiny_export, small_recording):
    with Detector.from_export(tiny_export, schedule=schedule) as det:
        got = {d.sample_token: d.to_nuscenes() for d in det.run(_recording(det, small_recording))}
    assert len(got) == 6 and all(got.values())
    assert _dumped(got) == _dumped(cli_results[schedule])


def test_step_gives_the_boxes_sparc_run_writes(cli_results, tiny_export, small_recording):
    with Detector.from_export(tiny_export, schedule="sequential") as det:
        got = {}
        for frame in _recording(det, small_recording):
            dets = det.step(frame)
            assert dets.status == Status.OK, dets.reasons
            assert dets.boxes.shape == (len(dets.scores), 9) and len(dets.labels) == len(dets.scores)
            got[dets.sample_token] = dets.to_nuscenes()
        assert [s.status for s in det.statuses] == [Status.OK] * 6
        assert det.timings.summary()["stages"]["fusion_decoder"]["n"] == 5  # 6 frames, 1 warm-up
    assert _dumped(got) == _dumped(cli_results["sequential"])


def _live(frame, drop: tuple[str, ...] = (), jpeg_bytes: tuple[str, ...] = (), camera_names=None) -> Frame:
    """The recorded frame rebuilt from arrays: images decoded here (or their JPEG bytes), radar PCDs
    read into [n, 18] arrays; no path is handed on."""
    cameras = {}
    for rec in frame.cameras:
        if rec is None or rec.channel in drop:
            continue
        with open(rec.path, "rb") as f:
            data = f.read()
        image = (
            data
            if rec.channel in jpeg_bytes
            else cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        )
        cameras[rec.channel] = CameraArrays(
            image=image,
            intrinsic=rec.intrinsic,
            sensor2ego=rec.sensor2ego,
            ego2global=rec.ego2global,
            timestamp_us=rec.timestamp_us,
            image_size=rec.image_size,
        )
    radars: dict[str, list[SweepArrays]] = {}
    for sw in frame.radars:
        radars.setdefault(sw.channel, []).append(
            SweepArrays(read_nuscenes_radar_pcd(sw.path), sw.sensor2ego, sw.ego2global, sw.timestamp_us)
        )
    names = camera_names or [r.channel for r in frame.cameras if r is not None]
    return Frame.from_arrays(
        cameras=cameras,
        camera_names=names,
        radars=radars,
        ego2global=frame.ego2global,
        timestamp_us=frame.timestamp_us,
        sample_token=frame.sample_token,
        scene_name=frame.scene_name,
        scene_token=frame.scene_token,
        scene_start=frame.scene_start,
        index_in_scene=frame.index_in_scene,
        ref2ego=frame.ref2ego,
    )


def test_frames_from_arrays_give_the_same_boxes(cli_results, tiny_export, small_recording):
    with Detector.from_export(tiny_export, schedule="pipelined") as det:
        live = [_live(f, jpeg_bytes=("CAM_BACK",)) for f in _recording(det, small_recording)]
        assert all(r.path == "" for f in live for r in [*f.cameras, *f.radars])
        got = {d.sample_token: d.to_nuscenes() for d in det.run(live)}
    assert _dumped(got) == _dumped(cli_results["pipelined"])


# --- errors and degraded input (stand-in graphs: fast) ------------------------------------------


@pytest.fixture
def dummy_det(dummy_export):
    with Detector.from_export(dummy_export, schedule="sequential", providers=("cpu",)) as det:
        yield det


def test_missing_camera_degrades_the_frame_with_a_reason_naming_it(dummy_det, small_recording):
    frame = next(iter(_recording(dummy_det, small_recording)))
    dets = dummy_det.step(_live(frame, drop=("CAM_BACK",), camera_names=dummy_det.config.camera_names))
    assert dets.status == Status.DEGRADED
    assert any("CAM_BACK" in r for r in dets.reasons), dets.reasons
    assert [i.sensor for i in dets.issues] == ["CAM_BACK"]
    assert len(dets.to_nuscenes()) > 0  # the other camera and the radar still detect


def test_wrong_image_size_degrades_the_frame(dummy_det, small_recording):
    frame = _live(next(iter(_recording(dummy_det, small_recording))))
    frame.cameras[0].data = frame.cameras[0].data[:100]  # a crop: no longer the calibrated size
    dets = dummy_det.step(frame)
    assert dets.status == Status.DEGRADED and any(
        "image_size" in r and "CAM_FRONT" in r for r in dets.reasons
    )


def test_reset_forgets_the_memory(dummy_det, small_recording):
    first, second = list(_recording(dummy_det, small_recording))[:2]
    dummy_det.step(first)
    assert dummy_det.step(second).memory == "carried"
    dummy_det.reset()
    assert dummy_det.step(second).memory.startswith("reset")


def test_a_frame_on_a_restored_memory_gives_the_boxes_of_the_snapshotted_detector(
    dummy_export, small_recording
):
    with Detector.from_export(dummy_export, schedule="sequential", providers=("cpu",)) as a:
        frames = list(_recording(a, small_recording))[:3]
        a.step(frames[0])
        a.step(frames[1])
        snap = a.memory_snapshot()
        want = a.step(frames[2])
    with Detector.from_export(dummy_export, schedule="sequential", providers=("cpu",)) as b:
        b.restore_memory(snap)
        got = b.step(frames[2])
    assert got.memory == "carried" and len(want.to_nuscenes()) > 0
    assert json.dumps(got.to_nuscenes()) == json.dumps(want.to_nuscenes())


def test_bad_export_dir_raises_the_typed_error(tmp_path):
    with pytest.raises(ManifestError, match="sparc-export") as e:
        Detector.from_export(tmp_path / "nope")
    assert isinstance(e.value, SparcRuntimeError) and isinstance(e.value, SparcError)


def test_unknown_option_raises_run_error(dummy_export):
    with pytest.raises(RunError, match="schedule"):
        Detector.from_export(dummy_export, schedule="parallel")
    with pytest.raises(RunError, match="max_boxes"):
        Detector.from_export(dummy_export, max_boxes=501)


def test_history_frames_bounds_the_held_records_and_the_summary_counts_all(dummy_export, small_recording):
    with Detector.from_export(
        dummy_export, schedule="pipelined", providers=("cpu",), history_frames=3
    ) as det:
        frames = list(_recording(det, small_recording))
        for _ in range(8):
            list(det.run(frames))
        total = 8 * len(frames)
        spans_per_frame = len(det.timings.spans) / len(det.timings.done)
        assert len(det.statuses) == 3 and len(det.timings.done) < 6 and spans_per_frame < 20
        assert len(det.timings._folded.sample) == 3
        s = det.timings.summary()
        assert s["frames"] == total and s["frames_measured"] == total - 1 and s["percentile_frames"] == 3
        assert s["stages"]["read"]["n"] == total - 1


def test_history_frames_below_one_raises_run_error(dummy_export):
    with pytest.raises(RunError, match="history_frames"):
        Detector.from_export(dummy_export, history_frames=0)


def test_unknown_scene_raises_recording_error(dummy_det, small_recording):
    with pytest.raises(RecordingError, match="scene-9999"):
        open_recording(small_recording, "v1.0-mini", config=dummy_det, scenes=["scene-9999"])


def test_closed_detector_refuses_to_run(dummy_export, small_recording):
    det = Detector.from_export(dummy_export, providers=("cpu",))
    frame = next(iter(open_recording(small_recording, config=det)))
    det.close()
    with pytest.raises(RunError, match="closed"):
        det.step(frame)


def test_closing_a_detector_hands_the_freed_heap_back(dummy_export, monkeypatch):
    import sparc.runtime.engine.detector as detector_module

    calls = []
    monkeypatch.setattr(detector_module, "release_free_heap", lambda: calls.append(1) or True)
    det = Detector.from_export(dummy_export, schedule="sequential")
    det.close()
    det.close()
    assert calls == [1]


def test_detections_carry_the_frames_views_dropped(dummy_det, small_recording, monkeypatch, dummy):
    dummy.report_views_dropped(monkeypatch, [4, 0])
    frames = list(_recording(dummy_det, small_recording))[:2]
    assert [d.views_dropped for d in dummy_det.run(frames)] == [4, 0]


def test_detector_warns_once_when_visible_views_are_dropped(
    dummy_det, small_recording, monkeypatch, dummy, caplog
):
    dummy.report_views_dropped(monkeypatch, [0, 3, 7])
    caplog.set_level(logging.WARNING, logger="sparc.runtime.engine.detector")
    for frame in list(_recording(dummy_det, small_recording))[:3]:
        dummy_det.step(frame)
    warned = [r.getMessage() for r in caplog.records if r.name == "sparc.runtime.engine.detector"]
    assert len(warned) == 1 and "frame 1" in warned[0] and "3 perspective-aggregation" in warned[0]
    assert "max_views_per_point=2" in warned[0]


# --- the temporal memory under time and pose faults on a recording --------------------------------
def _moved(frame, dt_us: int = 0, dx_m: float = 0.0, scene: str = "", start: bool | None = None):
    """A copy of `frame` with every stamp shifted by dt_us and every global pose moved dx_m along x, so
    its inputs in the reference frame are the same; scene: a new scene name/token (a test segment)."""
    f = copy.deepcopy(frame)
    move = np.eye(4)
    move[0, 3] = dx_m
    f.timestamp_us += dt_us
    f.ego2global = move @ f.ego2global
    for record in [c for c in f.cameras if c is not None] + list(f.radars):
        record.timestamp_us += dt_us
        record.ego2global = move @ record.ego2global
    if scene:
        f.scene_name = f.scene_token = scene
        f.sample_token = f"{scene}-{f.sample_token}"
    if start is not None:
        f.scene_start = start
    return f


def _faulted(f0, f1, f2, fault: str) -> list:
    """Three frames of one scene with `fault` at the second; the third keeps its step from the second."""
    shift = {
        "time_back": f0.timestamp_us - 500_000 - f1.timestamp_us,  # 0.5 s before the first
        "time_repeat": f0.timestamp_us - f1.timestamp_us,
        "time_gap": 5_000_000,
        "pose_jump": 0,
    }[fault]
    dx = 200.0 if fault == "pose_jump" else 0.0  # 200 m in 0.5 s: a relocalisation, not driving
    return [_moved(f0, scene=fault)] + [_moved(f, shift, dx, scene=fault) for f in (f1, f2)]


MEMORY_FAULTS = {
    "time_back": "memory reset: time went back 0.500 s",
    "time_repeat": "memory reset: timestamp repeated",
    "time_gap": "memory reset: time gap 5.",
    "pose_jump": "memory reset: ego pose jumped 20",  # 200 m and the drive's own step
}


def test_time_and_pose_faults_are_reported_and_the_frames_after_equal_a_fresh_start(
    dummy_det, small_recording
):
    """A time gap, time going back, a repeated stamp and a pose jump, each at the second frame of a
    segment: reported on that frame (degraded, memory reset), the next frame carried, and both equal to
    a run that starts fresh at the faulted frame."""
    frames = [f for f in _recording(dummy_det, small_recording) if f.scene_name == "scene-0001"]
    segments = [_faulted(*frames[:3], fault) for fault in MEMORY_FAULTS]
    faulted = list(dummy_det.run([f for seg in segments for f in seg]))
    dummy_det.reset()
    fresh = list(dummy_det.run([_moved(f, start=i == 0) for seg in segments for i, f in enumerate(seg[1:])]))
    for k, (fault, text) in enumerate(MEMORY_FAULTS.items()):
        hit, after = faulted[3 * k + 1], faulted[3 * k + 2]
        assert hit.status == Status.DEGRADED and hit.memory.startswith("reset (")
        assert [i.kind for i in hit.issues if i.kind.startswith("memory_")] == [f"memory_{fault}"]
        assert any(r.startswith(text) for r in hit.reasons), hit.reasons
        assert after.memory == "carried"
        for got, want in zip((hit, after), fresh[2 * k : 2 * k + 2]):
            np.testing.assert_allclose(got.scores, want.scores, atol=1e-6)
            np.testing.assert_allclose(got.boxes, want.boxes, atol=1e-5)
            np.testing.assert_array_equal(got.labels, want.labels)
