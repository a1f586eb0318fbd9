"""`open_recording`: the frames of a recorded drive, read for a model's cameras, radar sweeps and frame.

    det = Detector.from_export(EXPORT_DIR)
    for frame in open_recording(DATAROOT, "v1.0-mini", config=det, split="mini_val"):
        det.step(frame)

Formats: "nuscenes" (sources/nuscenes.py: the 13 JSON tables, 18-field radar PCDs), "truckscenes"
(sources/truckscenes.py) and "rosbag2" (sources/rosbag.py: a ROS 2 bag, DATAROOT the bag, `topics` a
topic-mapping YAML or None for the nuScenes rig; VERSION unused). The result is the source itself:
iterable (frames in time order, scene by scene), `len()` frames, `scene_names`, and `RADAR_FORMAT` (the
sweep layout the radar preprocessor reads). A recording that cannot be opened raises `RecordingError` naming it and the reason.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from sparc.config import SpaRCConfig
from sparc.runtime.errors import RecordingError
from sparc.runtime.sources.errors import InputError, SelectionError

FORMATS = ("nuscenes", "truckscenes", "rosbag2")
# the radar layout each format hands the preprocessor (Detector radar_format)
RADAR_FORMATS = {"nuscenes": "nuscenes", "truckscenes": "truckscenes", "rosbag2": "nuscenes"}


def open_recording(
    dataroot: str | os.PathLike,
    version: str = "v1.0-mini",
    *,
    config,
    split: str | None = None,
    scenes: Sequence[str] | None = None,
    format: str = "nuscenes",
    on_error: str = "degrade",
    topics: str | os.PathLike | None = None,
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
    if format == "rosbag2":
        from sparc.runtime.sources.rosbag import RosbagSource

        try:
            return RosbagSource(
                dataroot,
                topics,
                scenes=scenes,
                split=split,
                cameras=cfg.camera_names,
                sweeps=cfg.radar_sweeps,
                reference_frame=cfg.reference_frame,
                on_error=on_error,
            )
        except (SelectionError, InputError, OSError) as e:
            raise RecordingError(f"cannot read the ROS 2 bag {dataroot}: {e}") from e
    if topics is not None:
        raise RecordingError(f"topics={topics!r}: a topic mapping is for format='rosbag2'")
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
