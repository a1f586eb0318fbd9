"""Validation inputs: consecutive frames of a recording, preprocessed exactly as the runtime does.

`recording_frames` reads the first scene of a nuScenes- or TruckScenes-format recording (or writes a small
synthetic one with `make_recording` when none is given, in the format whose rig has the model's cameras:
a TruckScenes model is validated on TruckScenes frames), runs the runtime's camera and radar preprocessing and
its memory bookkeeping (ego_delta, dt, prev_exists), and returns one dict of graph inputs per frame
(names as in sparc.spec). The memory tensors themselves are not included: each backend carries its
own from frame to frame, which is what the validation checks. Frames without any recording (seeded
arrays) are `sparc.synth.frames.synthetic_frames` / `random_frame`.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from sparc.config import SpaRCConfig
from sparc.export.errors import ExportError
from sparc.export.logs import quiet_logger
from sparc.spec import fusion_decoder_spec


class FramesError(ExportError):
    """Validation frames cannot be read; the message names the recording."""


def table_format(folder: Path) -> str:
    """The recording format of a table folder: "truckscenes" (its ego_motion tables) or "nuscenes"."""
    return "truckscenes" if (folder / "ego_motion_cabin.json").is_file() else "nuscenes"


def generated_format(cfg: SpaRCConfig) -> str:
    """The generator format (sparc.synth.rig.FORMATS) whose rig has every camera of `cfg`."""
    from sparc.synth.rig import FORMATS

    for name, fmt in FORMATS.items():
        if set(cfg.camera_names) <= {m.channel for m in fmt.cameras}:
            return name
    raise FramesError(
        f"cameras {list(cfg.camera_names)}: no generated recording format has them "
        f"({', '.join(FORMATS)}); pass --validate-data with a recording of this rig"
    )


def find_version(dataroot: str | Path) -> str:
    """The table folder of a nuScenes-format DATAROOT (the first subfolder holding scene.json)."""
    root = Path(dataroot)
    found = sorted(p.parent.name for p in root.glob("*/scene.json"))
    if not found:
        raise FramesError(
            f"{root}: no <version>/scene.json found; pass a nuScenes-format DATAROOT "
            f"(or leave --validate-data out to use a generated recording)"
        )
    return found[0]


def recording_frames(
    cfg: SpaRCConfig,
    dataroot: str | Path | None,
    num_frames: int = 3,
    version: str | None = None,
    seed: int = 0,
    scene: int = 0,
) -> tuple[list[dict[str, np.ndarray]], str]:
    """(frames, description): `num_frames` consecutive preprocessed frames of the recording's scene
    number `scene` (in its scene table's order; default the first)."""
    if dataroot is None:
        with tempfile.TemporaryDirectory(prefix="sparc-validate-") as tmp:
            from sparc.synth import make_recording

            make_recording(tmp, scenes=1, frames=num_frames, seed=seed, format=generated_format(cfg))
            frames, desc = recording_frames(cfg, tmp, num_frames, None, seed)
            where = desc.split(", ", 1)[1]  # "scene ..., frames 0..n-1"
            return frames, f"a generated recording (make_recording seed={seed}), {where}"
    return _read_frames(cfg, Path(dataroot), num_frames, version or find_version(dataroot), scene)


def scene_count(dataroot: str | Path, version: str | None = None) -> int:
    """The number of scenes of a recording (scene table rows)."""
    import json

    version = version or find_version(dataroot)
    return len(json.loads((Path(dataroot) / version / "scene.json").read_text()))


def _read_frames(cfg: SpaRCConfig, root: Path, num_frames: int, version: str, index: int = 0):
    from sparc.runtime.io.load import load_frame
    from sparc.runtime.io.recording import source_class
    from sparc.runtime.preprocess.camera import CameraPreprocessor
    from sparc.runtime.preprocess.memory import MemoryState
    from sparc.runtime.preprocess.radar import RadarPreprocessor

    Source = source_class(table_format(root / version))
    # the model's cameras, sweeps per radar and reference frame, as the runtime's open_recording reads them
    kw = dict(cameras=cfg.camera_names, sweeps=cfg.radar_sweeps, reference_frame=cfg.reference_frame)
    with quiet_logger("sparc.runtime"):
        src = Source(root, version, **kw)
        if not src.scene_names:
            raise FramesError(f"{root}/{version}: the recording has no scenes")
        if index >= len(src.scene_names):
            raise FramesError(f"{root}/{version}: no scene {index}, the recording has {len(src.scene_names)}")
        scene = src.scene_names[index]
        src = Source(root, version, scenes=[scene], **kw)
        camera = CameraPreprocessor.from_config(cfg)
        radar = RadarPreprocessor.from_config(cfg)  # each sweep says its layout
        memory = MemoryState(fusion_decoder_spec(cfg))
        frames = []
        for frame in src:
            if len(frames) == num_frames:
                break
            loaded = load_frame(frame)  # the image bytes and radar points, as the read stage reads them
            cam, rad = camera(loaded), radar(loaded)
            feeds, _ = memory.feeds(frame)
            memory.commit(frame, {out: feeds[inp] for inp, out in memory.pairs})
            frames.append(
                {
                    "images": cam.images,
                    "ego2img": cam.ego2img,
                    **rad.arrays,  # radar_points, radar_valid and the encoder's index inputs (sparc.spec)
                    "ego_delta": feeds["ego_delta"],
                    "dt": feeds["dt"],
                    "prev_exists": feeds["prev_exists"],
                }
            )
    if len(frames) < num_frames:
        raise FramesError(
            f"{root}: scene {scene} has {len(frames)} frames, validation needs {num_frames} consecutive ones"
        )
    return frames, f"{root} ({version}), scene {scene}, frames 0..{num_frames - 1}"
