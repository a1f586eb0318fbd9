"""Rotations and rigid transforms: hand cases, round trips, rejection of malformed calibration."""

import numpy as np
import pytest

from sparc.calib import (
    CalibrationError,
    apply_points,
    apply_vectors,
    check_transform,
    compose,
    invert,
    make_transform,
    matrix_to_quat,
    quat_to_matrix,
)


def _random_pose(rng):
    q = rng.normal(size=4)
    return make_transform(q / np.linalg.norm(q), rng.normal(size=3) * 10)


def test_quaternion_matches_hand_case_90deg_about_z():
    s = np.sqrt(0.5)
    r = quat_to_matrix([s, 0.0, 0.0, s])  # 90 degrees about z: x axis -> y axis
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(r @ [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], atol=1e-12)


def test_quaternion_matches_hand_case_180deg_about_x():
    np.testing.assert_allclose(quat_to_matrix([0.0, 1.0, 0.0, 0.0]), np.diag([1.0, -1.0, -1.0]), atol=1e-12)


def test_matrix_to_quat_round_trips_including_large_angles():
    rng = np.random.default_rng(0)
    qs = [rng.normal(size=4) for _ in range(50)]
    qs += [[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [1e-9, 0, 1, 0]]  # 180-degree turns (w = 0)
    for q in qs:
        q = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
        q = -q if q[0] < 0 else q
        back = matrix_to_quat(quat_to_matrix(q))
        np.testing.assert_allclose(quat_to_matrix(back), quat_to_matrix(q), atol=1e-12)


def test_invert_composes_to_identity():
    rng = np.random.default_rng(1)
    for _ in range(20):
        t = _random_pose(rng)
        np.testing.assert_allclose(compose(t, invert(t)), np.eye(4), atol=1e-12)
        np.testing.assert_allclose(compose(invert(t), t), np.eye(4), atol=1e-12)


def test_points_round_trip_through_transform_and_inverse():
    rng = np.random.default_rng(2)
    t = _random_pose(rng)
    pts = rng.normal(size=(100, 3)) * 50
    np.testing.assert_allclose(apply_points(invert(t), apply_points(t, pts)), pts, atol=1e-10)


def test_compose_applies_right_to_left():
    rng = np.random.default_rng(3)
    a2b, b2c = _random_pose(rng), _random_pose(rng)
    pts = rng.normal(size=(10, 3))
    expected = apply_points(b2c, apply_points(a2b, pts))
    np.testing.assert_allclose(apply_points(compose(b2c, a2b), pts), expected, atol=1e-10)


def test_vectors_are_rotated_not_translated():
    t = make_transform([np.sqrt(0.5), 0, 0, np.sqrt(0.5)], [100.0, 200.0, 300.0])
    np.testing.assert_allclose(apply_vectors(t, [[2.0, 0.0, 0.0]]), [[0.0, 2.0, 0.0]], atol=1e-12)


@pytest.mark.parametrize(
    "quat, needle",
    [
        ([1.0, 0.1, 0.0, 0.0], "norm"),
        ([np.nan, 0.0, 0.0, 1.0], "NaN"),
        ([1.0, 0.0, 0.0], "shape"),
        ("abcd", "not numeric"),
    ],
)
def test_malformed_quaternion_raises_calibration_error_naming_sensor(quat, needle):
    with pytest.raises(CalibrationError, match=needle) as info:
        make_transform(quat, [0.0, 0.0, 0.0], sensor="RADAR_FRONT")
    assert info.value.sensor == "RADAR_FRONT" and "RADAR_FRONT" in str(info.value)


def test_nan_translation_raises_calibration_error_naming_sensor():
    with pytest.raises(CalibrationError, match="RADAR_BACK_LEFT"):
        make_transform([1.0, 0, 0, 0], [0.0, np.nan, 0.0], sensor="RADAR_BACK_LEFT")


def test_non_rigid_transform_is_rejected():
    m = np.eye(4)
    m[0, 0] = 2.0
    with pytest.raises(CalibrationError, match="CAM_BACK"):
        check_transform(m, sensor="CAM_BACK")
