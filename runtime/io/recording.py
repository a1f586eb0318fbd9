"""`open_recording`: the frames of a recorded drive, read for a model's cameras, radar sweeps and frame.

    det = Detector.from_export(EXPORT_DIR)
    for frame in open_recording(DATAROOT, "v1.0-mini", config=det, split="mini_val"):
        det.step(frame)

Formats: "nuscenes" (sources/nuscenes.py: the 13 JSON tables, 18-field radar PCDs), "truckscenes"
(sources/truckscenes.py), "rosbag2" (io/rosbag: a ROS 2 bag, DATAROOT the bag, `topics` a
topic-mapping YAML or None for the nuScenes rig; VERSION unused; a Foxglove protobuf MCAP file is
detected and read too) and "mcap-foxglove" (the same reader, DATAROOT must be a Foxglove protobuf
MCAP file). The result is the source itself:
iterable (frames in time order, scene by scene), `len()` frames, `scene_names`, and `RADAR_LAYOUT` (the
sweep layout the radar preprocessor reads). A recording that cannot be opened raises `RecordingError` naming it and the reason.

`Loops(source, repeat)` is the same frames `repeat` times over (`sparc-run --repeat`, the soak benchmark):
each frame carries its pass in `frame.loop`, and the first frame of every pass starts a scene, so the
temporal memory is reset at each loop start and every pass computes the same boxes.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator, Sequence

from sparc.config import SpaRCConfig
from sparc.runtime.errors import RecordingError
from sparc.runtime.io.errors import InputError, SelectionError

FORMATS = ("nuscenes", "truckscenes", "rosbag2", "mcap-foxglove")
TABLE_FORMATS = ("nuscenes", "truckscenes")  # the formats read from a table folder DATAROOT/VERSION
BAG_FORMATS = ("rosbag2", "mcap-foxglove")  # DATAROOT is one file or bag, read with a topic mapping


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
    repeat: int = 1,
):
    """The frames of DATAROOT/VERSION for a model.

    config: the model's `SpaRCConfig`, or a `Detector` (its camera names, radar sweeps per radar and
    reference frame decide what each frame holds). split: a name from VERSION/splits.json, or an
    official nuScenes split (val, mini_val, ...; needs nuscenes-devkit for the scene lists); scenes:
    scene names in run order (not both; neither: every scene). on_error: "degrade" = a bad record
    becomes a FrameIssue on its frame; "fail" = it raises while the frames are read. repeat: passes
    over the selected scenes (`Loops`; memory reset at each pass start).
    """
    source = _open(dataroot, version, config, split, scenes, format, on_error, topics)
    return source if repeat == 1 else Loops(source, repeat)


def source_class(format: str) -> type:
    """The reader class of a recording format (one of FORMATS): NuScenesSource, TruckScenesSource or
    RosbagSource (FoxgloveSource for mcap-foxglove). The table formats take (dataroot, version, ...), a
    bag (path, topic mapping, ...)."""
    if format not in FORMATS:
        raise RecordingError(f"format={format!r}: use one of {list(FORMATS)}")
    if format == "rosbag2":
        from sparc.runtime.io.rosbag.source import RosbagSource as Source
    elif format == "mcap-foxglove":
        from sparc.runtime.io.rosbag.source import FoxgloveSource as Source
    elif format == "truckscenes":
        from sparc.runtime.io.truckscenes import TruckScenesSource as Source
    else:
        from sparc.runtime.io.nuscenes import NuScenesSource as Source
    return Source


def _open(dataroot, version, config, split, scenes, format, on_error, topics):
    """The format's source (see open_recording)."""
    cfg = getattr(config, "config", config)
    if not isinstance(cfg, SpaRCConfig):
        raise RecordingError(f"config={type(config).__name__}: pass the model's SpaRCConfig or a Detector")
    Source = source_class(format)
    if format in BAG_FORMATS:
        where, what = topics, f"the {format} recording {dataroot}"  # its topic mapping, not a table version
    else:
        if topics is not None:
            raise RecordingError(
                f"topics={topics!r}: a topic mapping is for format {' or '.join(BAG_FORMATS)}"
            )
        where, what = version, f"the recording at {dataroot} ({version})"
    try:
        return Source(
            dataroot,
            where,
            scenes=scenes,
            split=split,
            cameras=cfg.camera_names,
            sweeps=cfg.radar_sweeps,
            reference_frame=cfg.reference_frame,
            on_error=on_error,
        )
    except (SelectionError, InputError, OSError) as e:
        raise RecordingError(f"cannot read {what}: {e}") from e


class Loops:
    """The frames of a recording `repeat` times over, pass after pass (a long run on a short drive).

    Frame `loop` is the pass (0, 1, ...); the first frame of each pass is marked `scene_start`, so the
    memory is reset at every loop start whatever the source says (a frame that needs no change is
    yielded as read, so one pass is the recording itself). The source is iterated once per
    pass (it must be re-iterable: a recording, or a list; not a one-shot generator). `len()` frames,
    `scene_names` and `RADAR_LAYOUT` as the source's."""

    def __init__(self, source, repeat: int = 1):
        if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
            raise RecordingError(f"repeat={repeat!r}: use a whole number of passes, 1 or more")
        if iter(source) is source:
            raise RecordingError(
                "repeat needs a re-iterable recording (open_recording's source, or a list of frames), "
                "not a one-shot iterator: it is read once per pass"
            )
        self.source, self.repeat = source, repeat

    def __len__(self) -> int:
        return len(self.source) * self.repeat

    def __getattr__(self, name: str):  # scene_names, RADAR_LAYOUT, ... of the source
        if name == "source":  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.source, name)

    def __iter__(self) -> Iterator:
        for loop in range(self.repeat):
            for i, frame in enumerate(self.source):
                start = frame.scene_start or i == 0
                if (loop, start) != (frame.loop, frame.scene_start):  # pass 0 of a recording: as read
                    frame = dataclasses.replace(frame, loop=loop, scene_start=start)
                yield frame
