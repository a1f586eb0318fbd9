"""Training frames through the runtime's own input path (one camera/radar path, no training copy).

`TrainFrames` opens a split with `sparc.runtime.sources.nuscenes.NuScenesSource`, runs each frame
through `CameraPreprocessor` / `RadarPreprocessor` exactly as `sparc-run` does, and pairs it with
its targets (sparc.train.targets). Frames are ordered scene by scene, frames in time order within a
scene (streaming training); `epoch_order(epoch)` is a seeded permutation of the scenes, so the frame
at any step is a pure function of (seed, step) and a resumed run sees the same frames.
The memory inputs (ego_delta, dt, prev_exists and the memory tensors) come from the runtime's
`sparc.runtime.state.MemoryState`, so resets follow the same rules as inference.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from sparc.runtime.preprocess.camera import CameraPreprocessor
from sparc.runtime.preprocess.radar import RadarPreprocessor
from sparc.runtime.sources.errors import InputError, SelectionError
from sparc.runtime.sources.nuscenes import NuScenesSource
from sparc.train.errors import TrainError
from sparc.train.targets import AnnotationIndex, FrameTargets


@dataclass
class PreparedFrame:
    """One frame's graph inputs (spec names, numpy) and targets."""

    frame: object  # the source's Frame (poses, tokens, scene_start)
    arrays: dict[str, np.ndarray]  # images, ego2img, the radar encoder's inputs (points, valid, indices)
    targets: FrameTargets | None


def open_source(data: str, version: str, split: str | None, cfg) -> NuScenesSource:
    """The recording's split as a NuScenesSource with the model's cameras, sweeps and reference frame."""
    try:
        return NuScenesSource(
            data,
            version,
            split=split,
            cameras=cfg.camera_names,
            sweeps=cfg.radar_sweeps,
            reference_frame=cfg.reference_frame,
            on_error="degrade",
        )
    except (InputError, SelectionError) as err:
        what = f"split {split!r}" if split else "the recording"
        raise TrainError(f"cannot open {what} of {data}/{version}: {err}") from err


class TrainFrames:
    """The frames of one split with targets; `with_targets=False` for unlabelled evaluation."""

    def __init__(
        self,
        data: str,
        version: str,
        split: str | None,
        cfg,
        seed: int = 0,
        cache_frames: int = 64,
        min_box_points: int = 1,
        with_targets: bool = True,
    ):
        self.cfg, self.seed = cfg, int(seed)
        self.source = open_source(data, version, split, cfg)
        self.frames = list(self.source)  # records only (paths and poses), no file bytes
        if not self.frames:
            raise TrainError(f"split {split!r} of {data}/{version} has no frames; pick a split with scenes")
        broken = [f for f in self.frames if f.error is not None]
        if broken:
            raise TrainError(
                f"{len(broken)} frame(s) of split {split!r} cannot be built (first: {broken[0].label}: "
                f"{broken[0].error}); fix the recording or train on a split without them"
            )
        self.scenes: list[list[int]] = []
        for i, f in enumerate(self.frames):
            if f.scene_start or not self.scenes:
                self.scenes.append([])
            self.scenes[-1].append(i)
        self.annotations = None
        if with_targets:
            self.annotations = AnnotationIndex(self.source, cfg.class_names, min_box_points)
            labelled = sum(1 for f in self.frames if self.annotations.boxes.get(f.sample_token))
            if labelled == 0:
                raise TrainError(
                    f"no annotated boxes of the classes {list(cfg.class_names)} in split {split!r} of "
                    f"{data}/{version} ({self.annotations.num_annotations} sample_annotation records "
                    "in the recording); training needs a labelled recording"
                )
        self.camera = CameraPreprocessor.from_config(cfg)
        self.radar = RadarPreprocessor.from_config(cfg, self.source.RADAR_FORMAT)
        self._cache: OrderedDict[int, PreparedFrame] = OrderedDict()
        self.cache_frames = int(cache_frames)

    def __len__(self) -> int:
        return len(self.frames)

    def epoch_order(self, epoch: int) -> list[int]:
        """Frame indices of one epoch: scenes in a seeded random order, frames in time order."""
        perm = np.random.default_rng([self.seed, epoch]).permutation(len(self.scenes))
        return [i for s in perm for i in self.scenes[s]]

    def frame_at(self, step: int) -> int:
        """The frame index trained at 0-based `step` (epochs of len(self) steps)."""
        epoch, pos = divmod(step, len(self.frames))
        return self.epoch_order(epoch)[pos]

    def prepared(self, index: int) -> PreparedFrame:
        """Graph inputs and targets of frame `index` (kept in an LRU cache of `cache_frames`)."""
        if index in self._cache:
            self._cache.move_to_end(index)
            return self._cache[index]
        frame = self.frames[index]
        cam, rad = self.camera(frame), self.radar(frame)
        arrays = {"images": cam.images, "ego2img": cam.ego2img, **rad.arrays}
        targets = None
        if self.annotations is not None:
            targets = self.annotations.targets(
                frame.sample_token, frame.ref2global, self.cfg.point_cloud_range
            )
        out = PreparedFrame(frame, arrays, targets)
        if self.cache_frames > 0:
            self._cache[index] = out
            while len(self._cache) > self.cache_frames:
                self._cache.popitem(last=False)
        return out
