"""Rigid 4x4 transforms (float64): make, check, invert, compose, apply to points and to vectors.

Naming: `a2b` maps coordinates in frame a to frame b (p_b = a2b @ p_a); `compose(b2c, a2b) = a2c`.
"""

from __future__ import annotations

import numpy as np

from sparc.calib.errors import CalibrationError
from sparc.calib.rotation import _as_float_array, check_rotation, quat_to_matrix


def make_transform(rotation, translation, *, sensor: str | None = None) -> np.ndarray:
    """(4, 4) transform from a [w, x, y, z] quaternion (4,) or a (3, 3) rotation, and a (3,) translation."""
    if _shape(rotation) == (3, 3):
        r = check_rotation(rotation, sensor=sensor)
    else:  # a quaternion; quat_to_matrix rejects anything else with a CalibrationError
        r = quat_to_matrix(rotation, sensor=sensor)
    t = _as_float_array(translation, (3,), "translation", sensor)
    out = np.eye(4, dtype=np.float64)
    out[:3, :3] = r
    out[:3, 3] = t
    return out


def check_transform(mat, *, sensor: str | None = None, what: str = "transform") -> np.ndarray:
    """`mat` as a finite (4, 4) float64 rigid transform; raises CalibrationError naming `sensor`."""
    m = _as_float_array(mat, (4, 4), what, sensor)
    if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
        raise CalibrationError(f"{what} last row is {m[3].tolist()}, expected [0, 0, 0, 1]", sensor=sensor)
    check_rotation(m[:3, :3], sensor=sensor)
    return m


def invert(mat) -> np.ndarray:
    """Inverse of a rigid transform (R^T, -R^T t), exact up to float64 rounding."""
    m = np.asarray(mat, dtype=np.float64)
    out = np.eye(4, dtype=np.float64)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


def compose(*mats) -> np.ndarray:
    """Product left to right: compose(c2d, b2c, a2b) = a2d."""
    out = np.eye(4, dtype=np.float64)
    for m in mats:
        out = out @ np.asarray(m, dtype=np.float64)
    return out


def apply_points(mat, points) -> np.ndarray:
    """Transforms (..., 3) points (rotation and translation); float64 out."""
    m = np.asarray(mat, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ m[:3, :3].T + m[:3, 3]


def apply_vectors(mat, vectors) -> np.ndarray:
    """Rotates (..., 3) vectors (velocities, directions): no translation; float64 out."""
    m = np.asarray(mat, dtype=np.float64)
    return np.asarray(vectors, dtype=np.float64) @ m[:3, :3].T


def _shape(value) -> tuple[int, ...] | None:
    """Shape of `value` as an array, None when it is not one (ragged or non-numeric)."""
    try:
        return np.asarray(value, dtype=np.float64).shape
    except (TypeError, ValueError):
        return None
