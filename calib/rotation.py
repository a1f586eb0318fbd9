"""Unit quaternions (w, x, y, z; nuScenes order) <-> 3x3 rotation matrices, float64."""

from __future__ import annotations

import math

import numpy as np

from sparc.calib.errors import CalibrationError

# |norm - 1| above this is a malformed quaternion (recorded quaternions are normalised to ~1e-9).
QUAT_NORM_TOL = 1e-3


def check_quaternion(q, *, sensor: str | None = None) -> np.ndarray:
    """`q` as a (4,) float64 unit quaternion; raises CalibrationError if it is not one."""
    arr = _as_float_array(q, (4,), "rotation quaternion", sensor)
    norm = float(np.linalg.norm(arr))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise CalibrationError(
            f"rotation quaternion {arr.tolist()} has norm {norm:.6f}, not 1 (tolerance {QUAT_NORM_TOL})",
            sensor=sensor,
        )
    return arr / norm


def quat_to_matrix(q, *, sensor: str | None = None) -> np.ndarray:
    """(4,) quaternion [w, x, y, z] -> (3, 3) rotation matrix (active rotation, R @ v rotates v)."""
    w, x, y, z = check_quaternion(q, sensor=sensor)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ],
        dtype=np.float64,
    )


def matrix_to_quat(rot, *, sensor: str | None = None) -> np.ndarray:
    """(3, 3) rotation matrix -> (4,) unit quaternion [w, x, y, z] with w >= 0."""
    r = check_rotation(rot, sensor=sensor)
    tr = np.trace(r)
    if tr > 0:  # Shepperd's method: divide by the largest of 4 candidates for stability
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0] * 4
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = np.asarray(q, dtype=np.float64)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def yaw_matrix(yaw: float) -> np.ndarray:
    """(3, 3) rotation by `yaw` radians about z (counter-clockwise seen from above, x towards y)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_quat(yaw: float) -> list[float]:
    """[w, x, y, z] of the rotation by `yaw` radians about z, in closed form (same rotation as yaw_matrix)."""
    return [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]


def check_rotation(rot, *, sensor: str | None = None, tol: float = 1e-5) -> np.ndarray:
    """`rot` as a (3, 3) float64 proper rotation (orthonormal, det +1); raises CalibrationError."""
    r = _as_float_array(rot, (3, 3), "rotation matrix", sensor)
    err = float(np.abs(r @ r.T - np.eye(3)).max())
    if err > tol or np.linalg.det(r) < 0:
        raise CalibrationError(
            f"rotation matrix is not a proper rotation (|R R^T - I| = {err:.2e}, "
            f"det = {np.linalg.det(r):.4f})",
            sensor=sensor,
        )
    return r


def _as_float_array(value, shape: tuple[int, ...], what: str, sensor: str | None) -> np.ndarray:
    """`value` as a finite float64 array of `shape`; CalibrationError naming `what` otherwise."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"{what} is not numeric: {value!r} ({exc})", sensor=sensor) from None
    if arr.shape != shape:
        raise CalibrationError(f"{what} has shape {arr.shape}, expected {shape}", sensor=sensor)
    if not np.isfinite(arr).all():
        raise CalibrationError(f"{what} contains NaN or inf: {arr.tolist()}", sensor=sensor)
    return arr
