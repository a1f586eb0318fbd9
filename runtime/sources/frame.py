"""The frame a source yields: one keyframe's sensor records (paths, calibration, poses), no bytes.

File bytes are read when the frame is processed, so frames can be prefetched cheaply. All matrices
are float64; `sensor2ego` maps sensor coordinates to the ego frame at that sensor's timestamp and
`ego2global` is the ego pose at that timestamp.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sparc.runtime.sources.errors import FrameIssue, InputError


@dataclass
class CameraRecord:
    channel: str
    path: str
    timestamp_us: int
    intrinsic: np.ndarray  # (3, 3) float64
    sensor2ego: np.ndarray  # (4, 4) float64
    ego2global: np.ndarray  # (4, 4) float64, ego pose at the camera's timestamp
    image_size: tuple[int, int] | None = None  # (w, h) as recorded in the table, None if not recorded


@dataclass
class RadarSweepRecord:
    channel: str
    path: str
    timestamp_us: int
    sensor2ego: np.ndarray  # (4, 4) float64
    ego2global: np.ndarray  # (4, 4) float64, ego pose at the sweep's timestamp
    is_key_frame: bool


@dataclass
class Frame:
    """One keyframe (sample) of a scene.

    ego2global: the keyframe reference pose (LIDAR_TOP keyframe's ego pose if present, else the first
    camera's). ref2ego: reference frame -> ego frame (identity when the reference frame is the ego).
    cameras: in the requested channel order, None for a camera missing from the tables.
    radars: every sweep of every radar, newest first within a radar.
    error: under on_error="degrade", the reason a frame could not be built (no usable reference pose);
    its cameras and radars are then empty and it must be recorded as failed, not run.
    """

    scene_name: str
    scene_token: str
    sample_token: str
    index_in_scene: int
    scene_start: bool
    timestamp_us: int
    ego2global: np.ndarray
    ref2ego: np.ndarray
    cameras: list[CameraRecord | None] = field(default_factory=list)
    radars: list[RadarSweepRecord] = field(default_factory=list)
    issues: list[FrameIssue] = field(default_factory=list)
    error: InputError | None = None  # set when the frame cannot be processed at all (record it as failed)

    @property
    def label(self) -> str:
        """How error messages name this frame: scene, sample token and index in the scene."""
        return f"scene {self.scene_name} sample {self.sample_token} #{self.index_in_scene}"

    @property
    def ref2global(self) -> np.ndarray:
        """Reference frame -> global, (4, 4) float64."""
        return self.ego2global @ self.ref2ego

    def sweeps_of(self, channel: str) -> list[RadarSweepRecord]:
        """The sweeps of one radar channel, newest first."""
        return [r for r in self.radars if r.channel == channel]
