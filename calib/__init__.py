"""Sensor geometry (numpy, float64): rotations, rigid transforms, intrinsics, resize/crop,
reference-frame projections, radar sweep transforms and ego motion. Torch-free."""

from sparc.calib.errors import CalibrationError
from sparc.calib.frames import reference_to_ego, relative_motion, sensor_to_reference, sweep_to_reference
from sparc.calib.image_aug import ImageAug, crop_with_padding
from sparc.calib.intrinsics import check_intrinsic, intrinsic_4x4
from sparc.calib.projection import ego2img, project
from sparc.calib.rotation import check_quaternion, check_rotation, matrix_to_quat, quat_to_matrix
from sparc.calib.transforms import (
    apply_points,
    apply_vectors,
    check_transform,
    compose,
    invert,
    make_transform,
)

__all__ = [
    "CalibrationError",
    "ImageAug",
    "apply_points",
    "apply_vectors",
    "check_intrinsic",
    "check_quaternion",
    "check_rotation",
    "check_transform",
    "compose",
    "crop_with_padding",
    "ego2img",
    "intrinsic_4x4",
    "invert",
    "make_transform",
    "matrix_to_quat",
    "project",
    "quat_to_matrix",
    "reference_to_ego",
    "relative_motion",
    "sensor_to_reference",
    "sweep_to_reference",
]
