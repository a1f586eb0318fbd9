"""Transforms between sensor, ego, reference and global frames, and ego motion between frames.

The reference frame is the frame boxes and radar points live in: the keyframe ego frame by default
(ref2ego = identity) or a sensor's frame, e.g. LIDAR_TOP (ref2ego = that sensor's sensor2ego).
"""

from __future__ import annotations

import numpy as np

from sparc.calib.errors import CalibrationError
from sparc.calib.transforms import check_transform, compose, invert


def reference_to_ego(reference_frame: str, sensor2ego_by_channel: dict[str, np.ndarray]) -> np.ndarray:
    """ref2ego for `reference_frame` ("ego" or a channel present in `sensor2ego_by_channel`)."""
    if reference_frame == "ego":
        return np.eye(4, dtype=np.float64)
    if reference_frame not in sensor2ego_by_channel:
        raise CalibrationError(
            f"reference frame {reference_frame!r} has no calibration in this frame; "
            f"use 'ego' or one of {sorted(sensor2ego_by_channel)}",
            sensor=reference_frame,
        )
    return check_transform(sensor2ego_by_channel[reference_frame], sensor=reference_frame)


def sensor_to_reference(sensor2ego, ref2ego) -> np.ndarray:
    """sensor -> reference for a sensor observed at the keyframe's ego pose."""
    return compose(invert(ref2ego), sensor2ego)


def sweep_to_reference(sweep_sensor2ego, sweep_ego2global, key_ego2global, ref2ego) -> np.ndarray:
    """Sweep sensor -> sweep ego -> global -> keyframe ego -> reference, (4, 4) float64.

    Apply it with apply_points to positions and apply_vectors to velocities (rotation only).
    """
    return compose(invert(ref2ego), invert(key_ego2global), sweep_ego2global, sweep_sensor2ego)


def relative_motion(prev_ref2global, cur_ref2global) -> np.ndarray:
    """Previous reference frame -> current reference frame (the decoder's `ego_delta`), float64."""
    return compose(invert(cur_ref2global), prev_ref2global)
