"""Reference frame -> network-input pixels (`ego2img`, sparc.spec convention) and a numpy projector."""

from __future__ import annotations

import numpy as np

from sparc.calib.image_aug import ImageAug
from sparc.calib.intrinsics import check_intrinsic, intrinsic_4x4
from sparc.calib.transforms import check_transform, compose, invert

DEPTH_EPS = 1e-5  # same as sparc.modules.projection: points at or behind it are not in front


def ego2img(
    intrinsic,
    sensor2ego,
    ref2ego,
    aug: ImageAug | None = None,
    *,
    sensor_ego2global=None,
    key_ego2global=None,
    sensor: str | None = None,
) -> np.ndarray:
    """(4, 4) float64 mapping reference-frame points (x, y, z, 1) to (u*z, v*z, z, 1) network pixels.

    Chain: reference -> keyframe ego (ref2ego) [-> global -> ego at the camera's timestamp, when
    both poses are given] -> camera (inverse sensor2ego) -> image (intrinsic) -> resize + crop (aug).
    Raises CalibrationError naming `sensor` for a malformed intrinsic or transform.
    """
    k = check_intrinsic(intrinsic, sensor=sensor)
    cam2ego = check_transform(sensor2ego, sensor=sensor, what="camera sensor2ego")
    ref2key = check_transform(ref2ego, sensor=sensor, what="ref2ego")
    key2cam_ego = np.eye(4)
    if sensor_ego2global is not None and key_ego2global is not None:
        cam_pose = check_transform(sensor_ego2global, sensor=sensor, what="camera ego pose")
        key_pose = check_transform(key_ego2global, sensor=sensor, what="keyframe ego pose")
        key2cam_ego = invert(cam_pose) @ key_pose
    aug_m = aug.matrix() if aug is not None else np.eye(4)
    return compose(aug_m, intrinsic_4x4(k), invert(cam2ego), key2cam_ego, ref2key)


def project(ego2img_mat, points) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) reference points -> (uv (..., 2), depth (...)); uv is meaningless where depth <= DEPTH_EPS."""
    m = np.asarray(ego2img_mat, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    cam = p @ m[:3, :3].T + m[:3, 3]  # (..., 3): u*z, v*z, z
    depth = cam[..., 2]
    return cam[..., :2] / np.maximum(depth, DEPTH_EPS)[..., None], depth
