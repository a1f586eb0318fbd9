"""nuScenes-format recordings read from their JSON tables (no devkit at run time).

`NuScenesSource` yields one `Frame` per sample (keyframe), scene by scene in time order: per camera the
keyframe image record, per radar the keyframe sweep and the previous ones along the `prev` chain, all
with their calibration and ego poses as float64 matrices. Bad records (missing calibration, broken
quaternions, timestamps out of order) raise a typed `InputError` under `on_error="fail"`, or become
`FrameIssue`s on the frame under `on_error="degrade"` (the default). A frame that cannot be built at
all (no usable reference pose) is still yielded, with `frame.error` set, so the run can record it.

A sensor without a keyframe record in a sample (its recording ends before it, say) gets its latest
record of the scene at most MISSING_KEYFRAME_WINDOW_US before the sample, reported on the frame as a
FrameIssue (KEYFRAME_FALLBACK_ACTION); with none that near, the camera is zero-filled or the radar
skipped. Bag sources apply the same policy (rosbag/source.py).

`TruckScenesSource` (truckscenes.py) reuses all of this with other tables and channels.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator, Sequence

import numpy as np

from sparc.calib import CalibrationError, reference_to_ego
from sparc.config import NUSCENES_CAMERAS
from sparc.errors import SparcError
from sparc.runtime.io.errors import (
    CalibrationInputError,
    CorruptFileError,
    InputError,
    MissingFileError,
    MissingRecordError,
    PathOutsideRootError,
    SelectionError,
    SensorTimeError,
    TimestampOrderError,
    check_policy,
    handle,
)
from sparc.runtime.io.frame import CameraRecord, Frame, RadarSweepRecord
from sparc.runtime.io.guard import inside_root
from sparc.runtime.io.nuscenes_records import SampleDataRecords
from sparc.runtime.io.tables import read_table_file, split_scenes

log = logging.getLogger(__name__)

NUSCENES_TABLES = (
    "attribute",
    "calibrated_sensor",
    "category",
    "ego_pose",
    "instance",
    "log",
    "map",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "sensor",
    "visibility",
)
# Tables this reader needs; the others only have to exist (the devkit reads them).
_USED_TABLES = ("calibrated_sensor", "ego_pose", "sample", "sample_data", "scene", "sensor")
NUSCENES_RADARS = (
    "RADAR_FRONT",
    "RADAR_FRONT_LEFT",
    "RADAR_FRONT_RIGHT",
    "RADAR_BACK_LEFT",
    "RADAR_BACK_RIGHT",
)
# A keyframe sensor's timestamp may differ from its sample's by at most this (nuScenes: <= ~50 ms).
MAX_KEYFRAME_OFFSET_US = 250_000
# A sensor without a keyframe record in a sample (e.g. its recording ends before the sample): its latest
# record at most this much before the sample is the frame's, and the frame says so (bag sources alike).
MISSING_KEYFRAME_WINDOW_US = 100_000
KEYFRAME_FALLBACK_ACTION = "nearest earlier record used as the keyframe"  # the FrameIssue's action
# An older radar sweep may be at most this much older than its sample (6 sweeps at 13 Hz: ~0.45 s).
MAX_SWEEP_AGE_US = 2_000_000
# What a record of the wrong shape raises while it is indexed or read (turned into CorruptFileError).
_MALFORMED = (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError)
# Errors of one sensor record that degrade that sensor only.
_SENSOR_ERRORS = (CalibrationInputError, PathOutsideRootError, SensorTimeError)


class NuScenesSource:
    """Frames of a nuScenes-format recording at `dataroot/version/*.json`.

    scenes: scene names to read (in that order) or None; split: a name from splits.json (not both).
    cameras / radars: channels in the order the frame lists them. sweeps: radar sweeps per radar
    (the keyframe sweep included). reference_frame: "ego" or a channel (e.g. "LIDAR_TOP").
    """

    TABLES: tuple[str, ...] = NUSCENES_TABLES
    DEFAULT_CAMERAS: tuple[str, ...] = NUSCENES_CAMERAS
    DEFAULT_RADARS: tuple[str, ...] = NUSCENES_RADARS
    POSE_CHANNELS: tuple[str, ...] = ("LIDAR_TOP",)  # keyframe pose: first of these present, else a camera
    RADAR_LAYOUT = "nuscenes"  # the field layout of this source's sweeps (RadarSweepRecord.layout)

    def __init__(
        self,
        dataroot: str | os.PathLike,
        version: str,
        scenes: Sequence[str] | None = None,
        split: str | None = None,
        cameras: Sequence[str] | None = None,
        radars: Sequence[str] | None = None,
        sweeps: int = 6,
        reference_frame: str = "ego",
        on_error: str = "degrade",
    ) -> None:
        self.dataroot, self.version = str(dataroot), version
        self.on_error = check_policy(on_error)
        if sweeps < 1:
            raise SelectionError(f"sweeps={sweeps}: need at least 1 (the keyframe sweep)")
        self.sweeps, self.reference_frame = int(sweeps), reference_frame
        self.cameras = tuple(self.DEFAULT_CAMERAS if cameras is None else cameras)
        self.radars = tuple(self.DEFAULT_RADARS if radars is None else radars)
        self._tables = self._load_tables()
        try:
            self._index()
            self._check_channels()
            self.scene_names = self._select_scenes(scenes, split)
            self._samples = {name: self._sample_chain(self._scene_by_name[name]) for name in self.scene_names}
        except SparcError:
            raise
        except _MALFORMED as err:
            raise self._malformed(err) from err

    # ------------------------------------------------------------------ public

    def __len__(self) -> int:
        return sum(len(s) for s in self._samples.values())

    def scene_samples(self, name: str) -> tuple[str, ...]:
        """The sample tokens of the selected scene `name` in time order (the frames __iter__ yields)."""
        if name not in self._samples:
            raise SelectionError(f"scene {name!r} is not selected here; selected: {list(self.scene_names)}")
        return tuple(self._samples[name])

    def __iter__(self) -> Iterator[Frame]:
        for name in self.scene_names:
            scene = self._scene_by_name[name]
            prev_ts = None
            for i, token in enumerate(self._samples[name]):
                try:
                    frame = self.frame(scene, token, i, prev_ts)
                except SparcError:
                    raise
                except _MALFORMED as err:
                    raise self._malformed(err) from err
                prev_ts = frame.timestamp_us if prev_ts is None else max(prev_ts, frame.timestamp_us)
                yield frame

    def _malformed(self, err: Exception) -> CorruptFileError:
        """A record of the wrong shape (a missing key, a value of the wrong type) as a typed error."""
        return CorruptFileError(
            f"the tables in {os.path.join(self.dataroot, self.version)} hold a malformed record "
            f"({type(err).__name__}: {err}); every record needs its fields with their nuScenes types"
        )

    def table(self, name: str) -> list[dict]:
        """The records of one table as read (for tools and tests)."""
        return self._tables[name]

    def table_path(self, name: str) -> str:
        return os.path.join(self.dataroot, self.version, f"{name}.json")

    def read_table(self, name: str) -> list[dict]:
        """Any of the recording's tables, read on first use and kept (e.g. sample_annotation, instance
        and category for training targets; frames never need them)."""
        if name not in self._tables:
            if name not in self.TABLES:
                raise SelectionError(f"unknown table {name!r}; this source reads {list(self.TABLES)}")
            records = read_table_file(self.table_path(name), name)
            self._tables[name] = records
        return self._tables[name]

    # ------------------------------------------------------------------ loading and indexing

    def _load_tables(self) -> dict[str, list[dict]]:
        folder = os.path.join(self.dataroot, self.version)
        if not os.path.isdir(folder):
            raise MissingFileError(
                f"no table folder {folder}",
                file=folder,
                action=f"pass the dataroot that contains {self.version}/ and its tables",
            )
        tables = {}
        for name in self.TABLES:
            path = self.table_path(name)
            if not os.path.exists(path):
                raise MissingFileError(
                    f"table {name}.json is missing",
                    file=path,
                    action=f"a recording needs all {len(self.TABLES)} tables: {', '.join(self.TABLES)}",
                )
            if name in _USED_TABLES:
                tables[name] = read_table_file(path, name)
        return tables

    def _index(self) -> None:
        t = self._tables
        self._sensor = {r["token"]: r for r in t["sensor"]}
        self._calib = {r["token"]: r for r in t["calibrated_sensor"]}
        self._pose = {r["token"]: r for r in t["ego_pose"]}
        self._sample = {r["token"]: r for r in t["sample"]}
        self._sd = {r["token"]: r for r in t["sample_data"]}
        self._scene_by_name = {r["name"]: r for r in t["scene"]}
        self._key_sd: dict[str, dict[str, dict]] = {}  # sample token -> channel -> keyframe sample_data
        for sd in t["sample_data"]:
            if sd.get("is_key_frame"):
                self._key_sd.setdefault(sd["sample_token"], {})[self._channel_of(sd)] = sd
        self._records = SampleDataRecords(self._calib, self._pose, self.table_path)
        self._by_channel: dict[tuple[str, str], list[tuple[int, dict]]] | None = None  # see _fallback

    def _channel_records(self, scene_token: str, channel: str) -> list[tuple[int, dict]]:
        """(timestamp, sample_data) of one channel in one scene, by time (built on first use)."""
        if self._by_channel is None:
            self._by_channel = {}
            for sd in self._tables["sample_data"]:
                sample = self._sample.get(sd.get("sample_token", ""))
                if sample is not None and isinstance(sd.get("timestamp"), int):
                    key = (sample.get("scene_token", ""), self._channel_of(sd))
                    self._by_channel.setdefault(key, []).append((sd["timestamp"], sd))
            for recs in self._by_channel.values():
                recs.sort(key=lambda x: x[0])
        return self._by_channel.get((scene_token, channel), [])

    def _channel_of(self, sd: dict) -> str:
        """The sample_data's channel via its calibrated sensor, else from its path (samples/<CH>/...)."""
        cs = self._calib.get(sd.get("calibrated_sensor_token", ""))
        sensor = self._sensor.get(cs["sensor_token"]) if cs else None
        if sensor is not None:
            return sensor["channel"]
        parts = str(sd.get("filename", "")).replace("\\", "/").split("/")
        return parts[1] if len(parts) > 2 else "?"

    def _check_channels(self) -> None:
        known = sorted({s["channel"] for s in self._sensor.values()})
        for kind, chans in (("camera", self.cameras), ("radar", self.radars)):
            unknown = [c for c in chans if c not in known]
            if unknown:
                raise SelectionError(f"unknown {kind} channel(s) {unknown}; the sensor table has {known}")
        if self.reference_frame != "ego" and self.reference_frame not in known:
            raise SelectionError(f"reference_frame={self.reference_frame!r}: use 'ego' or one of {known}")

    def _select_scenes(self, scenes: Sequence[str] | None, split: str | None) -> list[str]:
        available = [r["name"] for r in self._tables["scene"]]
        if scenes is not None and split is not None:
            raise SelectionError("pass scenes or split, not both")
        if split is not None:
            scenes = split_scenes(os.path.join(self.dataroot, self.version), split, self._scene_by_name)
        if scenes is None:
            return available
        if isinstance(scenes, str):
            scenes = [scenes]
        unknown = [s for s in scenes if s not in self._scene_by_name]
        if unknown:
            raise SelectionError(f"unknown scene(s) {unknown}; this recording has {available}")
        return list(scenes)

    def _sample_chain(self, scene: dict) -> list[str]:
        """Sample tokens of a scene along next from first_sample_token."""
        tokens, token = [], scene.get("first_sample_token", "")
        while token:
            if token not in self._sample:
                raise CorruptFileError(
                    f"scene {scene['name']}: sample {token} (sample #{len(tokens)}) is "
                    f"not in the sample table",
                    file=self.table_path("sample"),
                )
            if len(tokens) > len(self._sample):
                raise CorruptFileError(
                    f"scene {scene['name']}: the sample next chain loops", file=self.table_path("sample")
                )
            tokens.append(token)
            token = self._sample[token].get("next", "")
        return tokens

    # ------------------------------------------------------------------ frames

    def frame(self, scene: dict, sample_token: str, index: int, prev_ts: int | None = None) -> Frame:
        """The Frame of one sample; `prev_ts` is the previous frame's timestamp (order check)."""
        sample = self._sample[sample_token]
        frame = Frame(
            scene_name=scene["name"],
            scene_token=scene["token"],
            sample_token=sample_token,
            index_in_scene=index,
            scene_start=index == 0,
            timestamp_us=int(sample["timestamp"]),
            ego2global=np.eye(4),
            ref2ego=np.eye(4),
        )
        keys = self._key_sd.get(sample_token, {})
        try:
            self._check_order(frame, prev_ts)
            frame.ego2global = self._reference_pose(frame, keys)
            frame.ref2ego = self._ref2ego(frame, keys)
        except InputError as err:
            if self.on_error == "fail":
                raise
            frame.error = err
            log.warning("frame cannot be processed: %s", err)
            return frame
        key = {ch: keys.get(ch) or self._fallback(frame, sample, ch) for ch in (*self.cameras, *self.radars)}
        frame.cameras = [self._camera(frame, key[ch], ch) for ch in self.cameras]
        frame.radars = [r for ch in self.radars for r in self._radar_sweeps(frame, key[ch], ch)]
        return frame

    def _fallback(self, frame: Frame, sample: dict, channel: str) -> dict | None:
        """A sensor without a keyframe record: its latest record of the scene at most
        MISSING_KEYFRAME_WINDOW_US before the sample, reported on the frame; None when there is none."""
        ts = int(sample["timestamp"])
        earlier = [
            (t, sd)
            for t, sd in self._channel_records(sample.get("scene_token", ""), channel)
            if ts - MISSING_KEYFRAME_WINDOW_US <= t <= ts
        ]
        if not earlier:
            return None
        t, sd = earlier[-1]
        err = MissingRecordError(
            f"no keyframe sample_data for this sensor; its record at {t} us ({(t - ts) / 1e6:+.3f} s) used",
            sensor=channel,
            file=self.table_path("sample_data"),
            frame=frame.label,
        )
        handle(err, self.on_error, frame.issues, KEYFRAME_FALLBACK_ACTION)
        return sd

    def _check_order(self, frame: Frame, prev_ts: int | None) -> None:
        if prev_ts is None or frame.timestamp_us > prev_ts:
            return
        err = TimestampOrderError(
            f"sample timestamp {frame.timestamp_us} is not after the previous sample's {prev_ts}",
            file=self.table_path("sample"),
            frame=frame.label,
        )
        handle(err, self.on_error, frame.issues, "memory reset: frame treated as a scene start")
        frame.scene_start = True

    def _reference_pose(self, frame: Frame, keys: dict[str, dict]) -> np.ndarray:
        """Ego pose of the first POSE_CHANNELS keyframe, else of the first camera keyframe."""
        candidates = [ch for ch in (*self.POSE_CHANNELS, *self.cameras) if ch in keys]
        last: InputError | None = None
        for ch in candidates:
            try:
                return self._records.ego2global(keys[ch], ch, frame)
            except CalibrationInputError as err:
                last = err
                handle(err, self.on_error, frame.issues, "next sensor's ego pose used as the keyframe pose")
        if last is not None:
            raise last
        raise MissingRecordError(
            f"no keyframe sample_data of {list(self.POSE_CHANNELS)} or any camera for "
            f"this sample, so it has no reference pose",
            file=self.table_path("sample_data"),
            frame=frame.label,
        )

    def _ref2ego(self, frame: Frame, keys: dict[str, dict]) -> np.ndarray:
        if self.reference_frame == "ego":
            return np.eye(4)
        ch = self.reference_frame
        if ch not in keys:
            raise MissingRecordError(
                f"reference frame {ch} has no keyframe sample_data in this sample",
                sensor=ch,
                file=self.table_path("sample_data"),
                frame=frame.label,
            )
        try:
            return reference_to_ego(ch, {ch: self._records.sensor2ego(keys[ch], ch, frame)})
        except CalibrationError as err:
            raise CalibrationInputError.from_calib(
                err, file=self.table_path("calibrated_sensor"), frame=frame.label
            ) from err

    def _camera(self, frame: Frame, sd: dict | None, channel: str) -> CameraRecord | None:
        if sd is None:
            handle(
                MissingRecordError(
                    "no keyframe sample_data for this camera",
                    sensor=channel,
                    file=self.table_path("sample_data"),
                    frame=frame.label,
                ),
                self.on_error,
                frame.issues,
                "camera zero-filled",
            )
            return None
        try:
            cs = self._records.calib_record(sd, channel, frame)
            intrinsic = self._records.intrinsic(cs, channel, frame)
            sensor2ego, pose = (
                self._records.sensor2ego(sd, channel, frame),
                self._records.ego2global(sd, channel, frame),
            )
            path = self._data_path(sd, channel, frame)
            self._records.check_time(sd, channel, frame, MAX_KEYFRAME_OFFSET_US)
        except _SENSOR_ERRORS as err:
            handle(err, self.on_error, frame.issues, "camera zero-filled")
            return None
        w, h = int(sd.get("width") or 0), int(sd.get("height") or 0)
        return CameraRecord(
            channel=channel,
            path=path,
            timestamp_us=int(sd["timestamp"]),
            intrinsic=intrinsic,
            sensor2ego=sensor2ego,
            ego2global=pose,
            image_size=(w, h) if w > 0 and h > 0 else None,
        )

    def _radar_sweeps(self, frame: Frame, sd: dict | None, channel: str) -> list[RadarSweepRecord]:
        """The keyframe sweep and up to sweeps-1 previous ones, newest first."""
        if sd is None:
            handle(
                MissingRecordError(
                    "no keyframe sample_data for this radar",
                    sensor=channel,
                    file=self.table_path("sample_data"),
                    frame=frame.label,
                ),
                self.on_error,
                frame.issues,
                "radar skipped",
            )
            return []
        out: list[RadarSweepRecord] = []
        first = sd
        while sd is not None and len(out) < self.sweeps:
            try:
                bound = MAX_KEYFRAME_OFFSET_US if sd is first else MAX_SWEEP_AGE_US
                self._records.check_time(sd, channel, frame, bound)
                out.append(
                    RadarSweepRecord(
                        channel=channel,
                        path=self._data_path(sd, channel, frame),
                        timestamp_us=int(sd["timestamp"]),
                        sensor2ego=self._records.sensor2ego(sd, channel, frame),
                        ego2global=self._records.ego2global(sd, channel, frame),
                        is_key_frame=bool(sd.get("is_key_frame")),
                        layout=self.RADAR_LAYOUT,
                    )
                )
            except _SENSOR_ERRORS as err:
                handle(err, self.on_error, frame.issues, "sweep skipped")
            sd = self._prev_sweep(frame, sd, channel)
        return out

    def _prev_sweep(self, frame: Frame, sd: dict, channel: str) -> dict | None:
        token = sd.get("prev", "")
        if not token:
            return None
        prev = self._sd.get(token)
        if prev is None:
            err: InputError = MissingRecordError(
                f"sample_data {sd['token']} has prev {token}, which is not in the table",
                sensor=channel,
                file=self.table_path("sample_data"),
                frame=frame.label,
            )
        elif int(prev["timestamp"]) >= int(sd["timestamp"]):
            err = TimestampOrderError(
                f"sweep {prev['filename']} ({prev['timestamp']}) is not older than its "
                f"next sweep {sd['filename']} ({sd['timestamp']})",
                sensor=channel,
                file=self.table_path("sample_data"),
                frame=frame.label,
            )
        else:
            return prev
        handle(err, self.on_error, frame.issues, "older sweeps of this radar not used")
        return None

    # ------------------------------------------------------------------ records -> matrices

    def _data_path(self, sd: dict, channel: str | None = None, frame: Frame | None = None) -> str:
        """The record's file under the data root; PathOutsideRootError (nothing opened) when its name
        is absolute, has a `..` or resolves through a symlink outside the root."""
        return inside_root(
            self.dataroot, sd.get("filename"), sensor=channel, frame=None if frame is None else frame.label
        )
