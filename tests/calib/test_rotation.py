"""Rotations about z (yaw_matrix, yaw_quat): hand case, and the same rotation as the general conversions."""

import math

import numpy as np

from sparc.calib.rotation import matrix_to_quat, quat_to_matrix, yaw_matrix, yaw_quat


def test_yaw_matrix_turns_x_towards_y():
    np.testing.assert_allclose(yaw_matrix(math.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_yaw_quat_is_the_rotation_of_yaw_matrix():
    for yaw in np.linspace(-7.0, 7.0, 29):
        np.testing.assert_allclose(quat_to_matrix(yaw_quat(float(yaw))), yaw_matrix(float(yaw)), atol=1e-12)
        q = matrix_to_quat(yaw_matrix(float(yaw)))
        np.testing.assert_allclose(abs(np.dot(q, yaw_quat(float(yaw)))), 1.0, atol=1e-12)  # same up to sign
