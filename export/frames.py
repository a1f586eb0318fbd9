"""Validation inputs: consecutive frames of a recording, preprocessed exactly as the runtime does.

`recording_frames` reads the first scene of a nuScenes-format recording (or writes a small synthetic
one with `make_recording` when none is given), runs the runtime's camera and radar preprocessing and
its memory bookkeeping (ego_delta, dt, prev_exists), and returns one dict of graph inputs per frame
(names as in sparc.spec). The memory tensors themselves are not included: each backend carries its
own from frame to frame, which is what the validation checks.
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from sparc.config import SpaRCConfig
from sparc.spec import fusion_decoder_spec

FRAME_INPUTS = ("images", "ego2img", "radar_points", "radar_valid", "ego_delta", "dt", "prev_exists")


class FramesError(RuntimeError):
    """Validation frames cannot be read; the message names the recording."""


def find_version(dataroot: str | Path) -> str:
    """The table folder of a nuScenes-format DATAROOT (the first subfolder holding scene.json)."""
    root = Path(dataroot)
    found = sorted(p.parent.name for p in root.glob("*/scene.json"))
    if not found:
        raise FramesError(f"{root}: no <version>/scene.json found; pass a nuScenes-format DATAROOT "
                          f"(or leave --validate-data out to use a generated recording)")
    return found[0]


@contextlib.contextmanager
def _quiet_runtime_logs() -> Iterator[None]:
    """The runtime reports every reduced radar cloud; during validation that is noise."""
    logger = logging.getLogger("sparc.runtime")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def recording_frames(cfg: SpaRCConfig, dataroot: str | Path | None, num_frames: int = 3,
                     version: str | None = None, seed: int = 0) -> tuple[list[dict[str, np.ndarray]], str]:
    """(frames, description): `num_frames` consecutive preprocessed frames of the first scene."""
    if dataroot is None:
        with tempfile.TemporaryDirectory(prefix="sparc-validate-") as tmp:
            from sparc.runtime.sources.synthetic import make_recording

            make_recording(tmp, scenes=1, frames=num_frames, seed=seed)
            frames, desc = recording_frames(cfg, tmp, num_frames, None, seed)
            where = desc.split(", ", 1)[1]  # "scene ..., frames 0..n-1"
            return frames, f"a generated recording (make_recording seed={seed}), {where}"
    return _read_frames(cfg, Path(dataroot), num_frames, version or find_version(dataroot))


def _read_frames(cfg: SpaRCConfig, root: Path, num_frames: int, version: str):
    from sparc.runtime.preprocess.camera import CameraPreprocessor
    from sparc.runtime.preprocess.radar import RadarPreprocessor
    from sparc.runtime.sources.nuscenes import NuScenesSource
    from sparc.runtime.state import MemoryState

    with _quiet_runtime_logs():
        src = NuScenesSource(root, version, cameras=cfg.camera_names, reference_frame=cfg.reference_frame)
        if not src.scene_names:
            raise FramesError(f"{root}/{version}: the recording has no scenes")
        scene = src.scene_names[0]
        src = NuScenesSource(root, version, scenes=[scene], cameras=cfg.camera_names,
                             reference_frame=cfg.reference_frame)
        camera, radar = CameraPreprocessor.from_config(cfg), RadarPreprocessor.from_config(cfg)
        memory = MemoryState(fusion_decoder_spec(cfg))
        frames = []
        for frame in src:
            if len(frames) == num_frames:
                break
            cam, rad = camera(frame), radar(frame)
            feeds, _ = memory.feeds(frame)
            memory.commit(frame, {out: feeds[inp] for inp, out in memory.pairs})
            frames.append({"images": cam.images, "ego2img": cam.ego2img, "radar_points": rad.points,
                           "radar_valid": rad.valid, "ego_delta": feeds["ego_delta"], "dt": feeds["dt"],
                           "prev_exists": feeds["prev_exists"]})
    if len(frames) < num_frames:
        raise FramesError(f"{root}: scene {scene} has {len(frames)} frames, validation needs {num_frames} "
                          f"consecutive ones")
    return frames, f"{root} ({version}), scene {scene}, frames 0..{num_frames - 1}"


def synthetic_frames(cfg: SpaRCConfig, num_frames: int = 3, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """Plausible frames without files (for tests): a ring of cameras looking outwards, radar points on
    the ground around the car, the car driving forward 2.5 m per 0.5 s frame."""
    rng = np.random.default_rng(seed)
    (h, w), n, p = cfg.image_size, cfg.num_cams, cfg.max_radar_points
    frames = []
    for i in range(num_frames):
        pts = np.zeros((p, 7), np.float32)
        m = int(p * 0.6)
        r, az = rng.uniform(3, 50, m), rng.uniform(-np.pi, np.pi, m)
        pts[:m, 0], pts[:m, 1], pts[:m, 2] = r * np.cos(az), r * np.sin(az), rng.uniform(-1, 2, m)
        pts[:m, 3:6] = rng.normal(0, [1, 3, 3], (m, 3))
        pts[:m, 6] = rng.choice([0.0, 0.08, 0.15, 0.23, 0.3, 0.38], m)
        delta = np.eye(4, dtype=np.float32)
        delta[0, 3] = -2.5 if i else 0.0
        frames.append({"images": rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8),
                       "ego2img": camera_ring(n, h, w), "radar_points": pts, "radar_valid": np.arange(p) < m,
                       "ego_delta": delta, "dt": np.array([0.5 if i else 0.0], np.float32),
                       "prev_exists": np.array([1.0 if i else 0.0], np.float32)})
    return frames


def camera_ring(n: int, h: int, w: int) -> np.ndarray:
    """ego2img [n, 4, 4] of n pinhole cameras at 1.5 m height, yawed evenly around the car."""
    f = w / (2 * np.tan(np.radians(35)))
    k = np.array([[f, 0, w / 2, 0], [0, f, h / 2, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    axes = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], float)  # ego -> camera axes
    out = []
    for i in range(n):
        yaw = 2 * np.pi * i / n
        c, s = np.cos(yaw), np.sin(yaw)
        ego2cam = np.eye(4)
        ego2cam[:3, :3] = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])  # rotate ego by -yaw
        ego2cam[2, 3] = -1.5
        out.append(k @ axes @ ego2cam)
    return np.stack(out).astype(np.float32)
