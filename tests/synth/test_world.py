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
