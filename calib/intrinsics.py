"""Pinhole camera intrinsics checks (undistorted images, so a 3x3 matrix suffices)."""

from __future__ import annotations

import numpy as np

from sparc.calib.errors import CalibrationError
from sparc.calib.rotation import _as_float_array


def check_intrinsic(k, *, sensor: str | None = None) -> np.ndarray:
    """`k` as a (3, 3) float64 pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]].

    Raises CalibrationError (naming `sensor`) when it is missing/empty, not 3x3, not finite, has
    non-positive focal lengths or a last row other than [0, 0, 1].
    """
    if k is None or (hasattr(k, "__len__") and len(k) == 0):
        raise CalibrationError(
            "camera_intrinsic is missing or empty; a camera needs its 3x3 matrix", sensor=sensor
        )
    m = _as_float_array(k, (3, 3), "camera_intrinsic", sensor)
    if m[0, 0] <= 0 or m[1, 1] <= 0:
        raise CalibrationError(
            f"camera_intrinsic focal lengths must be > 0, got fx={m[0, 0]}, fy={m[1, 1]}", sensor=sensor
        )
    if not np.allclose(m[2], (0.0, 0.0, 1.0)) or m[1, 0] != 0.0:
        raise CalibrationError(
            f"camera_intrinsic is not upper triangular with last row [0, 0, 1]: {m.tolist()}", sensor=sensor
        )
    return m


def intrinsic_4x4(k) -> np.ndarray:
    """(3, 3) intrinsics as a (4, 4) matrix mapping camera points to (u*z, v*z, z, 1)."""
    out = np.eye(4, dtype=np.float64)
    out[:3, :3] = np.asarray(k, dtype=np.float64)
    return out
