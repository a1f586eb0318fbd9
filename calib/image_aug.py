"""Resize + crop of a camera image to the network input, and the matching pixel transform.

The network input of camera n is `cv2.resize(image, resized_size, INTER_LINEAR)` followed by the
window [crop_y : crop_y + h, crop_x : crop_x + w] (zero padding where the window leaves the image).
nuScenes 1600x900 at scale 0.44 -> 704x396 -> bottom 256 rows -> 704x256 (crop_y = 140); the large
variant uses scale 0.88 -> 1408x792 -> bottom 512 rows (crop_y = 280).

Pixel convention (the one the training pipelines use, mmdet3d / StreamPETR `ida_mat`): a source
pixel coordinate u maps to u * sx - crop_x, with sx = resized_w / src_w (and likewise for v). The
exact half-pixel mapping of cv2.resize differs by 0.5 * (1 - sx) pixels (0.28 px at 0.44).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparc.calib.errors import CalibrationError


@dataclass(frozen=True)
class ImageAug:
    """scale: resize factor; crop_xy: (x, y) of the crop window's top-left corner in the resized
    image; out_size: (w, h) of the network input. `src_size` (w, h) fixes the resized size."""

    scale: float
    crop_xy: tuple[int, int]
    out_size: tuple[int, int]
    src_size: tuple[int, int]

    def __post_init__(self) -> None:
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise CalibrationError(f"ImageAug scale must be finite and > 0, got {self.scale}")
        if min(self.out_size) <= 0 or min(self.src_size) <= 0:
            raise CalibrationError(
                f"ImageAug sizes must be positive: out {self.out_size}, src {self.src_size}"
            )

    @classmethod
    def for_network(cls, src_size: tuple[int, int], image_size: tuple[int, int]) -> ImageAug:
        """Width-fitting resize and bottom crop: src_size (w, h) -> network image_size (H, W)."""
        out_h, out_w = image_size
        scale = out_w / src_size[0]
        resized_h = int(round(src_size[1] * scale))
        return cls(
            scale=scale, crop_xy=(0, resized_h - out_h), out_size=(out_w, out_h), src_size=tuple(src_size)
        )

    @property
    def resized_size(self) -> tuple[int, int]:
        """(w, h) after the resize."""
        return (int(round(self.src_size[0] * self.scale)), int(round(self.src_size[1] * self.scale)))

    def matrix(self) -> np.ndarray:
        """(4, 4) float64: source pixels (u*z, v*z, z, 1) -> network-input pixels (u'*z, v'*z, z, 1)."""
        (rw, rh), (sw, sh) = self.resized_size, self.src_size
        out = np.eye(4, dtype=np.float64)
        out[0, 0], out[1, 1] = rw / sw, rh / sh  # the per-axis factors cv2.resize really applies
        out[0, 2], out[1, 2] = -self.crop_xy[0], -self.crop_xy[1]  # times z: a shift after division
        return out

    def apply_points(self, uv) -> np.ndarray:
        """(..., 2) source pixel coordinates -> network-input pixel coordinates."""
        m = self.matrix()
        uv = np.asarray(uv, dtype=np.float64)
        return uv * np.array([m[0, 0], m[1, 1]]) + np.array([m[0, 2], m[1, 2]])

    def apply_image(self, image: np.ndarray) -> np.ndarray:
        """(h, w, 3) source image -> (out_h, out_w, 3) network input (same dtype)."""
        import cv2

        resized = cv2.resize(image, self.resized_size, interpolation=cv2.INTER_LINEAR)  # (rh, rw, 3)
        return crop_with_padding(resized, self.crop_xy, self.out_size)


def crop_with_padding(image: np.ndarray, crop_xy: tuple[int, int], out_size: tuple[int, int]) -> np.ndarray:
    """The (out_h, out_w, ...) window at crop_xy, zero where it leaves the image."""
    (x0, y0), (w, h) = crop_xy, out_size
    out = np.zeros((h, w, *image.shape[2:]), dtype=image.dtype)
    sx0, sy0 = max(x0, 0), max(y0, 0)
    sx1, sy1 = min(x0 + w, image.shape[1]), min(y0 + h, image.shape[0])
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out
