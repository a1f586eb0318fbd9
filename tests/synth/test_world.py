"""The generated world: actor velocities and the ego velocity are the time derivatives of the positions,
sensor mounts are proper rotations, and the sensor timelines run at the nuScenes rates."""

from __future__ import annotations

import numpy as np
import pytest

from sparc.calib.rotation import check_rotation
from sparc.synth.world import (
    CAMERAS,
    LIDAR,
    RADARS,
    camera_captures,
    lidar_captures,
    plan_scene,
    radar_captures,
    world_to_sensor,
)


@pytest.fixture(scope="module")
def plan():
    return plan_scene(seed=3, index=1, name="scene-x", frames=6)


def test_actor_velocities_are_the_time_derivative_of_their_centres(plan):
    t, h = 1.2, 1e-4
    numeric = (plan.states(t + h).centres - plan.states(t - h).centres) / (2 * h)  # (N, 3)
    np.testing.assert_allclose(plan.states(t).velocities, numeric, atol=1e-5)


def test_ego_velocity_is_the_time_derivative_of_the_ego_position(plan):
    t, h = 0.7, 1e-4
    numeric = (plan.ego_pose(t + h)[1] - plan.ego_pose(t - h)[1]) / (2 * h)
    np.testing.assert_allclose(plan.ego_velocity(t), numeric, atol=1e-6)


def test_every_mount_is_a_proper_rotation_and_world_to_sensor_inverts_the_sensor_pose(plan):
    for mount in (*CAMERAS, *RADARS, LIDAR):
        check_rotation(mount.rotation)
        rot, trans = world_to_sensor(plan, mount, 0.4)
        r_e, t_e = plan.ego_pose(0.4)
        origin = r_e @ np.array(mount.translation) + t_e  # the sensor's global position
        np.testing.assert_allclose(rot @ origin + trans, 0.0, atol=1e-9)


def test_every_sample_has_one_keyframe_per_sensor():
    plan = plan_scene(seed=0, index=0, name="s", frames=4)
    chains = [camera_captures(plan, i) for i in range(len(CAMERAS))]
    chains += [radar_captures(plan, i) for i in range(len(RADARS))] + [lidar_captures(plan)]
    for caps in chains:
        assert sorted(c.sample_index for c in caps if c.is_key_frame) == list(range(plan.frames))
        assert all(a.timestamp < b.timestamp for a, b in zip(caps, caps[1:]))


def test_without_camera_sweeps_a_camera_has_exactly_its_keyframes_at_the_same_times():
    plan = plan_scene(seed=0, index=0, name="s", frames=4)
    for i in range(len(CAMERAS)):
        keys = [c for c in camera_captures(plan, i) if c.is_key_frame]
        assert camera_captures(plan, i, sweeps=False) == keys


@pytest.fixture(scope="module")
def random_plans():
    return [plan_scene(seed=6, index=i, name=f"r{i}", frames=6, layout="random") for i in range(3)]


def test_ego_pitch_and_roll_appear_in_ego_pose_and_change_over_time(random_plans):
    for plan in random_plans:
        angles = []
        for t in np.linspace(0.0, 2.5, 6):
            rot, _ = plan.ego_pose(float(t))
            angles.append((np.arcsin(-rot[2, 0]), np.arctan2(rot[2, 1], rot[2, 2])))  # pitch, roll
        angles = np.degrees(angles)
        assert np.abs(angles).max() > 0.05 and np.ptp(angles[:, 0]) > 0.02 and np.ptp(angles[:, 1]) > 0.02


def test_boxes_and_ego_stand_on_the_tilted_ground_plane(random_plans):
    for plan in random_plans:
        assert np.hypot(*plan.ground.grade) > 0.0
        st = plan.states(1.0)
        bottom = st.centres[:, 2] - st.sizes[:, 2] / 2
        np.testing.assert_allclose(bottom, plan.ground.height(st.centres[:, :2]), atol=1e-9)
        _, trans = plan.ego_pose(1.0)
        assert trans[2] == pytest.approx(float(plan.ground.height(trans[:2])), abs=1e-9)


def test_actor_yaws_are_not_only_along_or_against_the_road(random_plans):
    offsets = np.array(
        [a.yaw_offset for p in random_plans for a in p.actors if a.motion in ("moving", "parked")]
    )
    off_axis = np.abs(np.sin(offsets))  # 0 along or against the road
    assert (off_axis > 0.02).mean() > 0.5 and (off_axis > 0.2).sum() >= 3


def test_camera_intrinsics_and_mounts_differ_between_scenes_within_a_rigs_tolerance(random_plans):
    fx = np.array([[m.intrinsic[0] for m in p.fmt.cameras] for p in random_plans])  # (scenes, cams)
    nominal = np.array([m.intrinsic[0] for m in CAMERAS])
    assert np.all(np.ptp(fx, axis=0) > 0.0)
    assert np.abs(fx / nominal - 1.0).max() < 0.06
    for p in random_plans:
        for m, n in zip(p.fmt.cameras, CAMERAS):
            assert np.abs(np.subtract(m.translation, n.translation)).max() < 0.1
            assert abs(m.yaw_deg - n.yaw_deg) < 2.0 and abs(m.pitch_deg) < 2.0 and abs(m.roll_deg) < 2.0
        assert p.fmt.radars == RADARS  # only the cameras are jittered


def test_unannotated_clutter_stands_beside_the_actors_without_overlapping_them(random_plans):
    for plan in random_plans:
        clutter = [a for a in plan.props if a.cls.detection_name == "clutter"]
        assert clutter
        st, props = plan.states(0.0), plan.prop_states()
        idx = [i for i, a in enumerate(plan.props) if a.cls.detection_name == "clutter"]
        gap = np.linalg.norm(props.centres[idx, None, :2] - st.centres[None, :, :2], axis=-1)  # (c, N)
        assert gap.min() > 0.3


def test_ego_velocity_is_the_time_derivative_of_the_ego_position_on_a_slope(random_plans):
    plan, t, h = random_plans[0], 0.7, 1e-4
    numeric = (plan.ego_pose(t + h)[1] - plan.ego_pose(t - h)[1]) / (2 * h)
    assert abs(numeric[2]) > 0.0 or plan.ego_speed == 0.0
    np.testing.assert_allclose(plan.ego_velocity(t), numeric, atol=1e-6)
