"""Intrinsics checks, resize + crop, ego2img and the reference-frame / ego-motion transforms."""

import cv2
import numpy as np
import pytest

from sparc.calib import (
    CalibrationError,
    ImageAug,
    apply_points,
    apply_vectors,
    check_intrinsic,
    compose,
    ego2img,
    invert,
    make_transform,
    project,
    reference_to_ego,
    relative_motion,
    sweep_to_reference,
)

K_FRONT = np.array([[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]])
# nuScenes-like CAM_FRONT mount: camera z forward = ego x, camera x right = -ego y, camera y down = -ego z.
CAM_ROT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _cam2ego():
    return make_transform(CAM_ROT, [1.7, 0.0, 1.5])


@pytest.mark.parametrize(
    "k, needle",
    [
        ([], "missing or empty"),
        (None, "missing or empty"),
        (np.eye(2), "shape"),
        ([[np.nan, 0, 800], [0, 1000, 450], [0, 0, 1]], "NaN"),
        ([[-1000, 0, 800], [0, 1000, 450], [0, 0, 1]], "focal"),
    ],
)
def test_malformed_intrinsic_raises_calibration_error_naming_sensor(k, needle):
    with pytest.raises(CalibrationError, match=needle) as info:
        check_intrinsic(k, sensor="CAM_FRONT_LEFT")
    assert "CAM_FRONT_LEFT" in str(info.value)


def test_ego2img_rejects_missing_intrinsic_naming_sensor():
    with pytest.raises(CalibrationError, match="CAM_BACK"):
        ego2img([], _cam2ego(), np.eye(4), sensor="CAM_BACK")


@pytest.mark.parametrize("image_size, scale, crop_y", [((256, 704), 0.44, 140), ((512, 1408), 0.88, 280)])
def test_network_aug_matches_the_nuscenes_recipe(image_size, scale, crop_y):
    aug = ImageAug.for_network((1600, 900), image_size)
    assert aug.scale == pytest.approx(scale) and aug.crop_xy == (0, crop_y)
    assert aug.apply_image(np.zeros((900, 1600, 3), np.uint8)).shape == (*image_size, 3)


def test_projected_point_stays_on_the_same_image_content_after_resize_and_crop():
    aug = ImageAug.for_network((1600, 900), (256, 704))
    point_ego = np.array([[20.0, -3.0, 0.5]])  # ahead, a bit right, below the camera
    full = ego2img(K_FRONT, _cam2ego(), np.eye(4))
    ((u, v),) = project(full, point_ego)[0]
    image = np.zeros((900, 1600, 3), np.uint8)
    cv2.circle(image, (int(round(u)), int(round(v))), 6, (255, 255, 255), -1)
    net = aug.apply_image(image)
    ((un, vn),) = project(ego2img(K_FRONT, _cam2ego(), np.eye(4), aug), point_ego)[0]
    ys, xs = np.nonzero(net[..., 0] > 127)
    assert abs(xs.mean() - un) < 1.0 and abs(ys.mean() - vn) < 1.0


def test_ego2img_in_a_sensor_reference_frame_equals_ego_frame_projection():
    lidar2ego = make_transform([np.cos(0.3), 0, 0, np.sin(0.3)], [0.9, 0.0, 1.8])
    pts_ref = np.random.default_rng(0).uniform(-5, 5, size=(20, 3)) + [20, 0, 0]
    via_ref = project(ego2img(K_FRONT, _cam2ego(), lidar2ego), pts_ref)[0]
    via_ego = project(ego2img(K_FRONT, _cam2ego(), np.eye(4)), apply_points(lidar2ego, pts_ref))[0]
    np.testing.assert_allclose(via_ref, via_ego, atol=1e-9)


def test_ego2img_compensates_ego_motion_between_keyframe_and_camera_time():
    key_pose = make_transform([1, 0, 0, 0], [100.0, 50.0, 0.0])
    cam_pose = make_transform([1, 0, 0, 0], [100.5, 50.0, 0.0])  # ego drove 0.5 m forward
    pt_key = np.array([[20.0, 1.0, 0.0]])
    moved = ego2img(K_FRONT, _cam2ego(), np.eye(4), sensor_ego2global=cam_pose, key_ego2global=key_pose)
    still = ego2img(K_FRONT, _cam2ego(), np.eye(4))
    np.testing.assert_allclose(project(moved, pt_key)[0], project(still, pt_key - [0.5, 0, 0])[0], atol=1e-9)


def test_reference_to_ego_unknown_channel_lists_available():
    with pytest.raises(CalibrationError, match="LIDAR_TOP"):
        reference_to_ego("LIDAR_FOO", {"LIDAR_TOP": np.eye(4)})


def test_sweep_to_reference_maps_a_static_world_point_to_the_same_place():
    rng = np.random.default_rng(4)
    world = np.array([[30.0, 40.0, 1.0]])
    sweep_pose = make_transform(_unit(rng.normal(size=4)), rng.normal(size=3))
    key_pose = make_transform(_unit(rng.normal(size=4)), rng.normal(size=3))
    radar2ego = make_transform(_unit(rng.normal(size=4)), rng.normal(size=3))
    lidar2ego = make_transform(_unit(rng.normal(size=4)), rng.normal(size=3))
    in_radar = apply_points(invert(compose(sweep_pose, radar2ego)), world)
    in_ref = apply_points(sweep_to_reference(radar2ego, sweep_pose, key_pose, lidar2ego), in_radar)
    np.testing.assert_allclose(in_ref, apply_points(invert(compose(key_pose, lidar2ego)), world), atol=1e-9)


def test_sweep_to_reference_rotates_velocities():
    yaw = make_transform([np.sqrt(0.5), 0, 0, np.sqrt(0.5)], [0, 0, 0])  # radar looks left
    t = sweep_to_reference(yaw, np.eye(4), np.eye(4), np.eye(4))
    np.testing.assert_allclose(apply_vectors(t, [[5.0, 0.0, 0.0]]), [[0.0, 5.0, 0.0]], atol=1e-12)


def test_relative_motion_composes_to_the_absolute_poses():
    rng = np.random.default_rng(5)
    poses = [make_transform(_unit(rng.normal(size=4)), rng.normal(size=3) * 100) for _ in range(4)]
    acc = np.eye(4)
    for prev, cur in zip(poses[:-1], poses[1:]):
        delta = relative_motion(prev, cur)
        np.testing.assert_allclose(compose(cur, delta), prev, atol=1e-9)
        acc = compose(delta, acc)
    np.testing.assert_allclose(acc, compose(invert(poses[-1]), poses[0]), atol=1e-9)


def _unit(q):
    return q / np.linalg.norm(q)
