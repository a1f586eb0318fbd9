"""`open_recording`: the frames of a recorded drive, read for a model's cameras, radar sweeps and frame.

    det = Detector.from_export(EXPORT_DIR)
    for frame in open_recording(DATAROOT, "v1.0-mini", config=det, split="mini_val"):
        det.step(frame)

Formats: "nuscenes" (sources/nuscenes.py: the 13 JSON tables, 18-field radar PCDs) and "truckscenes"
(sources/truckscenes.py). The result is the source itself: iterable (frames in time order, scene by
scene), `len()` frames, `scene_names`, and `RADAR_FORMAT` (the sweep layout the radar preprocessor
reads). A recording that cannot be opened raises `RecordingError` naming it and the reason.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from sparc.config import SpaRCConfig
from sparc.runtime.errors import RecordingError
from sparc.runtime.sources.errors import InputError, SelectionError

FORMATS = ("nuscenes", "truckscenes")


def open_recording(
    dataroot: str | os.PathLike,
    version: str = "v1.0-mini",
    *,
    config,
    split: str | None = None,
    scenes: Sequence[str] | None = None,
    format: str = "nuscenes",
    on_error: str = "degrade",
):
    """The frames of DATAROOT/VERSION for a model.

    config: the model's `SpaRCConfig`, or a `Detector` (its camera names, radar sweeps per radar and
    reference frame decide what each frame holds). split: a name from VERSION/splits.json, or an
    official nuScenes split (val, mini_val, ...; needs nuscenes-devkit for the scene lists); scenes:
    scene names in run order (not both; neither: every scene). on_error: "degrade" = a bad record
    becomes a FrameIssue on its frame; "fail" = it raises while the frames are read.
    """
    cfg = getattr(config, "config", config)
    if not isinstance(cfg, SpaRCConfig):
        raise RecordingError(f"config={type(config).__name__}: pass the model's SpaRCConfig or a Detector")
    if format not in FORMATS:
        raise RecordingError(f"format={format!r}: use one of {list(FORMATS)}")
    if format == "truckscenes":
        from sparc.runtime.sources.truckscenes import TruckScenesSource as Source
    else:
        from sparc.runtime.sources.nuscenes import NuScenesSource as Source
    try:
        return Source(
            dataroot,
            version,
            scenes=scenes,
            split=split,
            cameras=cfg.camera_names,
            sweeps=cfg.radar_sweeps,
            reference_frame=cfg.reference_frame,
            on_error=on_error,
        )
    except (SelectionError, InputError, OSError) as e:
        raise RecordingError(f"cannot read the recording at {dataroot} ({version}): {e}") from e
