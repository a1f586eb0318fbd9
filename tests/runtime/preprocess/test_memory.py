"""The decoder memory between frames: ego_delta/dt/prev_exists and the resets."""

from __future__ import annotations

import numpy as np
import pytest

from sparc.config import reduced_config
from sparc.runtime.preprocess.memory import MemoryPolicy, MemoryState, StateError, memory_events
from sparc.spec import fusion_decoder_spec


@pytest.fixture()
def spec():
    return fusion_decoder_spec(reduced_config("tiny"))


def _new_outputs(spec, value):
    return {
        o: np.full(t.shape, value, np.float32) for o, t in ((t.name, t) for t in spec.outputs if t.state_of)
    }


def _frames(dummy, n=3, **kw):
    return dummy.make_frames("A", n, **kw)


def test_ego_delta_maps_previous_reference_frame_into_current(dummy, spec):
    state = MemoryState(spec)
    f0, f1 = _frames(dummy, 2, yaw_rate=0.4, speed=12.0)
    state.commit(f0, _new_outputs(spec, 1.0))
    feeds, info = state.feeds(f1)
    p_global = np.array([1830.0, 905.0, 1.0, 1.0])  # a static point ~2 km from the origin
    p_prev = np.linalg.inv(f0.ref2global) @ p_global
    p_cur = np.linalg.inv(f1.ref2global) @ p_global
    np.testing.assert_allclose(feeds["ego_delta"].astype(np.float64) @ p_prev, p_cur, atol=1e-4)
    assert feeds["ego_delta"].dtype == np.float32 and info.prev_exists


def test_dt_and_prev_exists_when_carried(dummy, spec):
    state = MemoryState(spec)
    f0, f1 = _frames(dummy, 2, step_us=499_987)
    state.commit(f0, _new_outputs(spec, 2.0))
    feeds, info = state.feeds(f1)
    assert feeds["dt"].tolist() == [np.float32(0.499987)]
    assert feeds["prev_exists"].tolist() == [1.0]
    assert np.all(feeds["mem_embed"] == 2.0) and info.reset_reason is None


def test_scene_start_feeds_zero_memory(dummy, spec):
    state = MemoryState(spec)
    f0, f1 = _frames(dummy, 2)
    state.commit(f0, _new_outputs(spec, 3.0))
    f1.scene_start = True
    feeds, info = state.feeds(f1)
    assert feeds["prev_exists"].tolist() == [0.0] and feeds["dt"].tolist() == [0.0]
    assert all(not np.any(feeds[t.name]) for t in spec.state_inputs)
    np.testing.assert_array_equal(feeds["ego_delta"], np.eye(4, dtype=np.float32))
    assert info.reset_reason == "scene start"


def test_gap_longer_than_limit_resets(dummy, spec):
    state = MemoryState(spec, max_gap_s=1.0)
    f0, f1 = _frames(dummy, 2, step_us=1_000_001)
    state.commit(f0, _new_outputs(spec, 1.0))
    feeds, info = state.feeds(f1)
    assert feeds["prev_exists"].tolist() == [0.0] and "gap" in info.reset_reason


def test_gap_at_the_limit_carries(dummy, spec):
    state = MemoryState(spec, max_gap_s=1.0)
    f0, f1 = _frames(dummy, 2, step_us=1_000_000)
    state.commit(f0, _new_outputs(spec, 1.0))
    assert state.feeds(f1)[1].prev_exists


def test_timestamp_not_advancing_resets(dummy, spec):
    state = MemoryState(spec)
    f0, f1 = _frames(dummy, 2, step_us=0)
    state.commit(f0, _new_outputs(spec, 1.0))
    feeds, info = state.feeds(f1)
    assert feeds["prev_exists"].tolist() == [0.0] and "timestamp" in info.reset_reason


def test_other_scene_resets(dummy, spec):
    state = MemoryState(spec)
    state.commit(dummy.make_frames("A", 1)[0], _new_outputs(spec, 1.0))
    b = dummy.make_frames("B", 2)[1]  # not flagged as a scene start
    assert state.feeds(b)[1].reset_reason == "new scene"


def test_feeds_do_not_change_the_state(dummy, spec):
    state = MemoryState(spec)
    f0, f1, f2 = _frames(dummy, 3)
    state.commit(f0, _new_outputs(spec, 5.0))
    state.feeds(f1)  # f1 "fails": never committed
    feeds, info = state.feeds(f2)
    assert np.all(feeds["mem_embed"] == 5.0)
    assert feeds["dt"].tolist() == [1.0]  # measured from f0, the last committed frame


def test_commit_without_state_outputs_is_an_error(dummy, spec):
    with pytest.raises(StateError, match="lack the state tensors"):
        MemoryState(spec).commit(_frames(dummy, 1)[0], {"scores": np.zeros(3)})


def test_memory_with_nan_is_not_carried(dummy, spec):
    state = MemoryState(spec)
    f0, f1 = _frames(dummy, 2)
    outs = _new_outputs(spec, 1.0)
    outs["new_mem_embed"][3, 5] = np.nan
    assert "NaN" in state.commit(f0, outs)
    feeds, info = state.feeds(f1)
    assert feeds["prev_exists"].tolist() == [0.0] and not np.any(feeds["mem_embed"])
    assert "NaN" in info.reset_reason


# --- MemoryPolicy on synthetic stamps and poses -------------------------------------------------
def _pose(x: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
    pose = np.eye(4)
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[0, 3] = x
    return pose


@pytest.mark.parametrize(
    ("dt_s", "kind", "text"),
    [
        (-0.5, "time_back", "time went back 0.500 s"),
        (0.0, "time_repeat", "timestamp repeated"),
        (2.5, "time_gap", "time gap 2.500 s > 2 s"),
    ],
)
def test_policy_names_each_time_fault(dt_s, kind, text):
    got_kind, reason = MemoryPolicy().time_fault(dt_s)
    assert got_kind == kind and reason.startswith(text)


def test_policy_accepts_a_normal_step_and_motion():
    policy = MemoryPolicy()
    assert policy.time_fault(0.5) is None
    assert policy.pose_fault(_pose(), _pose(x=15.0, yaw_deg=20.0), 0.5) is None  # 30 m/s, 40 deg/s


def test_policy_calls_a_translation_beyond_max_speed_a_pose_jump():
    policy = MemoryPolicy(max_speed_mps=40.0, slack_m=0.5)
    assert policy.pose_fault(_pose(), _pose(x=20.4), 0.5) is None
    kind, text = policy.pose_fault(_pose(), _pose(x=20.6), 0.5)
    assert kind == "pose_jump" and "20.6 m in 0.500 s (limit 20.5 m)" in text


def test_policy_calls_a_rotation_beyond_max_yaw_rate_a_pose_jump():
    policy = MemoryPolicy(max_yaw_rate_dps=60.0, slack_deg=2.0)
    assert policy.pose_fault(_pose(), _pose(yaw_deg=31.0), 0.5) is None
    assert policy.pose_fault(_pose(), _pose(yaw_deg=33.0), 0.5)[0] == "pose_jump"


def test_policy_with_a_non_positive_limit_is_a_state_error():
    with pytest.raises(StateError, match="max_speed_mps"):
        MemoryPolicy(max_speed_mps=0.0).check()


@pytest.mark.parametrize(
    ("shift_us", "move_m", "kind"),
    [
        (-1_000_000, 0.0, "memory_time_back"),
        (-500_000, 0.0, "memory_time_repeat"),
        (0, 500.0, "memory_pose_jump"),
    ],
)
def test_a_fault_resets_the_memory_and_is_reported(dummy, spec, shift_us, move_m, kind):
    state = MemoryState(spec)
    f0, f1 = _frames(dummy, 2)
    f1.timestamp_us += shift_us
    f1.ego2global[0, 3] += move_m
    state.commit(f0, _new_outputs(spec, 1.0))
    feeds, info = state.feeds(f1)
    assert feeds["prev_exists"].tolist() == [0.0] and not np.any(feeds["mem_embed"])
    assert info.fault.kind == kind and str(info.fault).startswith("memory reset: ")
    assert info.to_dict()["memory"] == f"reset ({info.reset_reason})"


def test_a_scene_start_is_a_reset_but_not_a_fault(dummy, spec):
    state = MemoryState(spec)
    f0, f1 = _frames(dummy, 2)
    f1.scene_start = True
    f1.ego2global[0, 3] += 500.0  # a new drive starts anywhere
    state.commit(f0, _new_outputs(spec, 1.0))
    info = state.feeds(f1)[1]
    assert not info.prev_exists and info.fault is None


def test_memory_events_count_carried_frames_and_resets_by_kind():
    texts = ["reset (scene start)", "carried", "carried", "reset (time went back 0.500 s)", "not run"]
    texts += ["reset (ego pose jumped 50.0 m in 0.500 s (limit 35.5 m))", "reset (time gap 3.000 s > 2 s)"]
    assert memory_events(texts) == {
        "carried": 2,
        "scene_start": 1,
        "time_back": 1,
        "time_gap": 1,
        "pose_jump": 1,
    }


def test_a_restored_snapshot_feeds_the_next_frame_what_the_snapshotted_state_would(dummy, spec):
    f0, f1 = _frames(dummy, 2)
    state = MemoryState(spec)
    state.commit(f0, _new_outputs(spec, 2.0))
    other = MemoryState(spec)
    other.restore(state.snapshot())
    want, got = state.feeds(f1)[0], other.feeds(f1)[0]
    assert sorted(got) == sorted(want)
    assert all(np.array_equal(got[k], want[k]) for k in want)


def test_a_snapshot_is_a_copy_later_frames_do_not_change(dummy, spec):
    f0, f1 = _frames(dummy, 2)
    state = MemoryState(spec)
    state.commit(f0, _new_outputs(spec, 2.0))
    snap = state.snapshot()
    state.commit(f1, _new_outputs(spec, 5.0))
    assert all((v == 2.0).all() for v in snap.arrays.values())


def test_restoring_a_snapshot_of_another_decoders_state_is_an_error(dummy, spec):
    state = MemoryState(spec)
    snap = state.snapshot()
    wrong = type(snap)({k: v[:1] for k, v in snap.arrays.items()}, snap.prev, snap.discarded)
    with pytest.raises(StateError, match="same export"):
        state.restore(wrong)
