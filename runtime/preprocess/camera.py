"""Camera records of a Frame -> the camera backbone's `images` and the decoder's `ego2img`.

Per camera: read the JPEG bytes (or take the record's in-memory JPEG bytes / BGR array), decode with OpenCV (BGR), check the decoded size against the size
recorded in the table (or `expected_size`), resize + crop to the network input (calib.ImageAug) and
build ego2img from the calibration (reference frame -> network-input pixels, ego motion between the
keyframe and the camera's timestamp included). A missing, corrupt or wrongly sized image is zero-filled
and recorded as a FrameIssue (on_error="degrade") or raised as an InputError (on_error="fail"). A
camera absent from the tables (None in frame.cameras) is zero-filled with an all-zero ego2img, so no
point projects into it; the source has already recorded its issue.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from sparc.calib import CalibrationError, ImageAug, ego2img
from sparc.runtime.sources.errors import (
    CalibrationInputError,
    CorruptFileError,
    FrameIssue,
    ImageSizeError,
    InputError,
    MissingFileError,
    SelectionError,
    check_policy,
    handle,
)
from sparc.runtime.sources.frame import CameraRecord, Frame

ZERO_FILLED = "camera zero-filled"


@dataclass
class CameraInput:
    """The camera branch's inputs for one frame (a `sparc.runtime.types.StageInput`)."""

    images: np.ndarray  # (N, H, W, 3) uint8 BGR, network input
    ego2img: np.ndarray  # (N, 4, 4) float32
    valid: np.ndarray  # (N,) bool: False for a zero-filled camera
    issues: list[FrameIssue] = field(default_factory=list)

    @property
    def arrays(self) -> dict[str, np.ndarray]:
        """The camera backbone's and decoder's spec-named inputs."""
        return {"images": self.images, "ego2img": self.ego2img}

    @property
    def info(self) -> dict:
        return {"cameras_valid": int(self.valid.sum())}


class CameraPreprocessor:
    """Frame -> CameraInput for cameras in `cameras` order at network size `image_size` (H, W).

    expected_size: (w, h) every source image must have when its record carries no size (None: any).
    """

    def __init__(
        self,
        image_size: tuple[int, int],
        cameras: Sequence[str],
        on_error: str = "degrade",
        expected_size: tuple[int, int] | None = None,
    ) -> None:
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.cameras = tuple(cameras)
        self.on_error = check_policy(on_error)
        self.expected_size = None if expected_size is None else tuple(expected_size)
        self._augs: dict[tuple[int, int], ImageAug] = {}

    @classmethod
    def from_config(cls, cfg, on_error: str = "degrade") -> CameraPreprocessor:
        """From a SpaRCConfig (image_size, camera_names)."""
        return cls(cfg.image_size, cfg.camera_names, on_error)

    def aug(self, src_size: tuple[int, int]) -> ImageAug:
        """The resize + crop for a source image of (w, h) (cached per size)."""
        if src_size not in self._augs:
            self._augs[src_size] = ImageAug.for_network(src_size, self.image_size)
        return self._augs[src_size]

    def __call__(self, frame: Frame) -> CameraInput:
        self._check_order(frame)
        n, (h, w) = len(self.cameras), self.image_size
        out = CameraInput(
            images=np.zeros((n, h, w, 3), dtype=np.uint8),  # (N, H, W, 3)
            ego2img=np.zeros((n, 4, 4), dtype=np.float32),  # (N, 4, 4)
            valid=np.zeros(n, dtype=bool),
        )
        for i, rec in enumerate(frame.cameras):
            if rec is not None:
                self._camera(frame, rec, i, out)
        return out

    def _check_order(self, frame: Frame) -> None:
        names = [None if r is None else r.channel for r in frame.cameras]
        if len(names) != len(self.cameras) or any(c not in (None, e) for c, e in zip(names, self.cameras)):
            raise SelectionError(
                f"frame cameras {names} do not match the preprocessor's camera order "
                f"{list(self.cameras)}; build the source with cameras={list(self.cameras)}"
            )

    def _camera(self, frame: Frame, rec: CameraRecord, i: int, out: CameraInput) -> None:
        """Fills slot i: the network image (or zeros) and ego2img (when the source size is known)."""
        try:
            image = self._decode(rec)
            src_size = (image.shape[1], image.shape[0])
            self._check_size(rec, src_size)
        except InputError as err:
            handle(err.located(frame=frame.label), self.on_error, out.issues, ZERO_FILLED)
            image, src_size = None, rec.image_size or self.expected_size
        if src_size is not None:
            try:
                out.ego2img[i] = self._ego2img(frame, rec, self.aug(src_size))
            except CalibrationInputError as err:
                handle(err, self.on_error, out.issues, ZERO_FILLED)
                return
        if image is not None:
            out.images[i] = self.aug(src_size).apply_image(image)
            out.valid[i] = True

    def _decode(self, rec: CameraRecord) -> np.ndarray:
        """(h, w, 3) uint8 BGR of the record's in-memory image or file; MissingFileError / CorruptFileError."""
        if isinstance(rec.data, np.ndarray):
            return check_image_array(rec.data, rec.location, rec.channel)
        if rec.data is not None:  # encoded bytes (JPEG/PNG) handed over live
            return decode_image(bytes(rec.data), rec.location, rec.channel)
        try:
            with open(rec.path, "rb") as f:
                data = f.read()
        except FileNotFoundError:
            raise MissingFileError("image file does not exist", file=rec.path, sensor=rec.channel) from None
        except OSError as err:
            raise CorruptFileError(
                f"image file cannot be read ({err})", file=rec.path, sensor=rec.channel
            ) from err
        return decode_image(data, rec.path, rec.channel)

    def _check_size(self, rec: CameraRecord, src_size: tuple[int, int]) -> None:
        expected = rec.image_size or self.expected_size
        if expected is not None and tuple(expected) != src_size:
            raise ImageSizeError(
                f"decoded image is {src_size[0]}x{src_size[1]} but {expected[0]}x{expected[1]} is recorded",
                file=rec.location,
                sensor=rec.channel,
            )

    def _ego2img(self, frame: Frame, rec: CameraRecord, aug: ImageAug) -> np.ndarray:
        try:
            mat = ego2img(
                rec.intrinsic,
                rec.sensor2ego,
                frame.ref2ego,
                aug,
                sensor_ego2global=rec.ego2global,
                key_ego2global=frame.ego2global,
                sensor=rec.channel,
            )
        except CalibrationError as err:
            raise CalibrationInputError.from_calib(err, file=rec.location, frame=frame.label) from err
        return mat.astype(np.float32)


def decode_image(data: bytes, path: str, channel: str) -> np.ndarray:
    """JPEG/PNG bytes -> (h, w, 3) uint8 BGR; a truncated JPEG (no end marker) is a CorruptFileError."""
    if data[:2] == b"\xff\xd8" and not data.rstrip(b"\x00\r\n").endswith(b"\xff\xd9"):
        raise CorruptFileError(
            f"JPEG is truncated ({len(data)} bytes, no end-of-image marker)", file=path, sensor=channel
        )
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR) if data else None
    if image is None:
        raise CorruptFileError(f"image cannot be decoded ({len(data)} bytes)", file=path, sensor=channel)
    return image


def check_image_array(image: np.ndarray, where: str, channel: str) -> np.ndarray:
    """A live (h, w, 3) uint8 BGR image as it is; any other dtype or shape is a CorruptFileError."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
        raise CorruptFileError(
            f"image array must be (h, w, 3) uint8 BGR, got {image.dtype} {image.shape}",
            file=where,
            sensor=channel,
        )
    return image
