"""`RosbagSource`: the frames of a ROS 2 bag (MCAP or sqlite3), read with rosbags (the `ros` extra), or
of a Foxglove protobuf MCAP file (foxglove.py, the `foxglove` extra), told apart by its MCAP profile.

One `Frame` per frame trigger (see index.py), assembled like a nuScenes sample: per camera the image
nearest the frame time (sensor_msgs CompressedImage or Image, see images.py) with its CameraInfo, per
radar the sweep nearest the frame time and the sweeps before it (sensor_msgs PointCloud2, see
clouds.py), each with its own timestamp, its extrinsic (base frame -> the message's frame_id along the
tf tree) and the ego pose (map frame -> base frame), both at the message's own stamp (transforms.py).
With a trigger's "keyframes" {channel: stamp} each sensor's keyframe message is the one the tables
chose, not the nearest; a channel those keyframes lack (no keyframe record) gets its latest message at
most MISSING_KEYFRAME_WINDOW_US before the frame, reported on it: the folder source's policy (nuscenes.py).
Which topics carry what: the `TopicMapping` (mapping.py).

What makes the run impossible (an unknown topic, a camera without CameraInfo, a sensor without a
transform, every cloud of a radar lacking a field, a bag cut short or unreadable, no frames) raises at
open, naming topic and time; what affects one frame becomes a FrameIssue (or frame.error) on it, never a
skipped frame: a sensor message whose stamp is not after the one logged before it on its topic, or that
cannot be decoded, is not used and the frames logged near it say so; a frame trigger not after the
previous one is kept where it was logged, with its memory reset (as the nuScenes path does).
"""

from __future__ import annotations

import bisect
import logging
import os
from collections.abc import Iterator, Sequence

import numpy as np

from sparc.calib import CalibrationError, check_intrinsic, reference_to_ego
from sparc.config import NUSCENES_CAMERAS
from sparc.runtime.io.errors import (
    CalibrationInputError,
    CorruptFileError,
    InputError,
    MissingRecordError,
    SelectionError,
    TimestampOrderError,
    check_policy,
    handle,
)
from sparc.runtime.io.frame import CameraRecord, Frame, RadarSweepRecord
from sparc.runtime.io.nuscenes import KEYFRAME_FALLBACK_ACTION, MISSING_KEYFRAME_WINDOW_US
from sparc.runtime.io.rosbag.clouds import fields_dtype, radar_points
from sparc.runtime.io.rosbag.errors import MissingTransformError, TopicMappingError
from sparc.runtime.io.rosbag.foxglove import FoxgloveIndex, is_foxglove_mcap, require_foxglove_mcap
from sparc.runtime.io.rosbag.images import image_data
from sparc.runtime.io.rosbag.index import BagIndex, MsgRef, Trigger, nearest
from sparc.runtime.io.rosbag.mapping import TopicMapping
from sparc.runtime.io.rosbag.msgs import stamp_us

log = logging.getLogger(__name__)

CAMERA_TOLERANCE_US = 100_000  # nearest image farther than this from the frame time: camera missing
RADAR_TOLERANCE_US = 100_000


class RosbagSource:
    """Frames of a ROS 2 bag (a rosbag2 directory, or one .mcap / .db3 file) or a Foxglove MCAP file."""

    RADAR_LAYOUT = "nuscenes"  # sweeps are handed over as structured arrays with the 18 nuScenes fields

    def __init__(
        self,
        path: str | os.PathLike,
        mapping: TopicMapping | str | os.PathLike | None = None,
        scenes: Sequence[str] | None = None,
        split: str | None = None,
        cameras: Sequence[str] | None = None,
        sweeps: int = 6,
        reference_frame: str = "ego",
        on_error: str = "degrade",
        foxglove: bool = False,  # True: `path` must be a Foxglove protobuf MCAP file (mcap-foxglove)
    ) -> None:
        self.path = str(path)
        self.on_error = check_policy(on_error)
        if sweeps < 1:
            raise SelectionError(f"sweeps={sweeps}: need at least 1 (the keyframe sweep)")
        if split is not None:
            raise SelectionError(f"split={split!r}: a bag has no splits; select scenes with scenes=[...]")
        if mapping is None:
            mapping = TopicMapping.nuscenes()
        elif not isinstance(mapping, TopicMapping):
            mapping = TopicMapping.load(mapping)
        self.mapping, self.sweeps, self.reference_frame = mapping, int(sweeps), reference_frame
        self.cameras = tuple(NUSCENES_CAMERAS if cameras is None else cameras)
        self.radars = tuple(mapping.radars)
        if foxglove:
            require_foxglove_mcap(self.path)
        index = FoxgloveIndex if foxglove or is_foxglove_mcap(self.path) else BagIndex
        self._bag = index(self.path, mapping, self.cameras)
        self._check()
        self._select(scenes)

    # ------------------------------------------------------------------ public

    def __len__(self) -> int:
        return len(self._triggers)

    def __iter__(self) -> Iterator[Frame]:
        index_in_scene: dict[str, int] = {}
        prev_us: dict[str, int] = {}
        for trig in self._triggers:
            i = index_in_scene.get(trig.scene, 0)
            index_in_scene[trig.scene] = i + 1
            yield self.frame(trig, i, prev_us.get(trig.scene))
            prev_us[trig.scene] = trig.us

    def scene_samples(self, name: str) -> tuple[str, ...]:
        """The sample tokens of the selected scene `name` in time order (the frames __iter__ yields)."""
        if name not in self.scene_names:
            raise SelectionError(f"scene {name!r} is not selected here; selected: {list(self.scene_names)}")
        return tuple(t.sample_token for t in self._triggers if t.scene == name)

    def close(self) -> None:
        self._bag.close()

    @property
    def notes(self) -> list[str]:
        """What reading the bag changed without an error, for the run report: transforms and CameraInfo
        logged out of stamp order, which are used in stamp order (a tf tree from several publishers
        interleaves; images and clouds out of order are errors of their frames instead)."""
        return self._bag.notes

    # ------------------------------------------------------------------ checks at open

    def _check(self) -> None:
        """What makes the whole run impossible: raised now, naming topic and time."""
        m, bag = self.mapping, self._bag
        if not bag.all_triggers:
            where = m.frame_topic if m.frame_topic in bag.bag_topics else m.cameras[self.cameras[0]]["image"]
            raise MissingRecordError(f"the bag has no frames: no message on {where}", file=self.path)
        for ch in self.cameras:
            self._check_camera(ch)
        for ch, spec in m.radars.items():
            tp = bag.topics[spec["points"]]
            if not tp.msgs:
                continue  # degraded per frame
            self._check_extrinsic(ch, spec["points"], tp.msgs[0])
            if spec["points"] not in bag.good_cloud:  # every cloud lacks a field: raise, naming the first
                fields_dtype(ch, spec, bag.first_cloud[spec["points"]], self.path)
        if self.reference_frame != "ego" and self.reference_frame not in (*m.cameras, *m.radars):
            raise SelectionError(f"reference_frame={self.reference_frame!r}: not a mapped sensor")

    def _check_camera(self, ch: str) -> None:
        """A model camera has a topic, images, CameraInfo and an extrinsic."""
        m = self.mapping
        if ch not in m.cameras:
            raise TopicMappingError(
                f"the model's camera {ch} has no topic in the mapping (cameras: {sorted(m.cameras)})"
            )
        spec = m.cameras[ch]
        img = self._bag.topics[spec["image"]]
        if not img.msgs:
            raise MissingRecordError(f"topic {spec['image']} has no messages", sensor=ch, file=self.path)
        if not self._bag.infos.get(self._bag.info_topics[ch]):
            raise MissingRecordError(
                f"camera topic {spec['image']} (first image at {img.msgs[0].us / 1e6:.6f} s) has no "
                f"CameraInfo on {spec['info']}, nor on a topic with the images' frame_id "
                f"{img.msgs[0].frame_id!r}",
                sensor=ch,
                file=self.path,
                action="record the camera's CameraInfo (CameraCalibration), or name its topic in the topic "
                "mapping (info:)",
            )
        self._check_extrinsic(ch, spec["image"], img.msgs[0])

    def _check_extrinsic(self, ch: str, topic: str, first: MsgRef) -> None:
        """The sensor's frame_id descends from the base frame along the tf tree."""
        try:
            self._bag.transforms.chain(self.mapping.base_frame, first.frame_id)
        except MissingTransformError as err:
            err.reason = (
                f"topic {topic} (frame_id {first.frame_id!r}) at {first.us / 1e6:.6f} s: {err.reason}"
            )
            raise err.located(sensor=ch, file=self.path) from None

    def _select(self, scenes: Sequence[str] | None) -> None:
        all_triggers = self._bag.all_triggers
        names = list(dict.fromkeys(t.scene for t in all_triggers))
        if scenes is None:
            self.scene_names = names
        else:
            scenes = [scenes] if isinstance(scenes, str) else list(scenes)
            unknown = [s for s in scenes if s not in names]
            if unknown:
                raise SelectionError(f"unknown scene(s) {unknown}; this bag has {names}")
            self.scene_names = scenes
        self._triggers = [t for s in self.scene_names for t in all_triggers if t.scene == s]

    # ------------------------------------------------------------------ frames

    def frame(self, trig: Trigger, index: int, prev_us: int | None = None) -> Frame:
        """The frame of trigger `trig`; under on_error="degrade" never raises for its inputs: what
        affects one sensor is a FrameIssue, what leaves no frame to process is `frame.error`."""
        frame = Frame(
            scene_name=trig.scene,
            scene_token=trig.scene_token,
            sample_token=trig.sample_token,
            index_in_scene=index,
            scene_start=index == 0,
            timestamp_us=trig.us,
            ego2global=np.eye(4),
            ref2ego=np.eye(4),
        )
        try:
            self._check_order(frame, prev_us)
            self._fill(frame, trig)
        except (InputError, CalibrationError) as err:
            if self.on_error == "fail":
                raise
            frame.error = err if isinstance(err, InputError) else CalibrationInputError.from_calib(err)
            frame.error.located(file=self.path, frame=frame.label)
            log.warning("frame cannot be processed: %s", frame.error)
        return frame

    def _fill(self, frame: Frame, trig: Trigger) -> None:
        frame.ego2global = self._ego_pose(trig.us, frame)
        if self.reference_frame != "ego":
            s2e = self._extrinsic(self.reference_frame, self._ref_frame_id(), trig.us, frame)
            frame.ref2ego = reference_to_ego(self.reference_frame, {self.reference_frame: s2e})
        self._fallbacks: set[str] = set()  # channels whose keyframe is the nearest earlier message
        picks = self._pick(trig, frame)
        payload = self._payloads(picks, frame)
        frame.cameras = [self._camera(frame, ch, picks, payload) for ch in self.cameras]
        frame.radars = [r for ch in self.radars for r in self._radar(frame, ch, picks, payload)]

    def _check_order(self, frame: Frame, prev_us: int | None) -> None:
        """A trigger not after the previous one of its scene (as logged): the frame is processed at its
        stamp, its memory reset (as the nuScenes path does), and says so."""
        if prev_us is None or frame.timestamp_us > prev_us:
            return
        topic = self.mapping.frame_topic if self._bag.triggers_read else "the first camera's images"
        err = TimestampOrderError(
            f"frame time {frame.timestamp_us / 1e6:.6f} s on {topic} is not after the previous "
            f"frame's {prev_us / 1e6:.6f} s",
            file=self.path,
            frame=frame.label,
        )
        handle(err, self.on_error, frame.issues, "memory reset: frame treated as a scene start")
        frame.scene_start = True

    def _bad_near(self, frame: Frame, ch: str, topic: str, action: str) -> bool:
        """Records the messages of `topic` logged near the frame that were not used (out of order, or
        undecodable); True when there were any."""
        tol = CAMERA_TOLERANCE_US if ch in self.mapping.cameras else RADAR_TOLERANCE_US
        near = [
            (cls, r) for us, cls, r in self._bag.bad.get(topic, []) if abs(us - frame.timestamp_us) <= tol
        ]
        for cls, reason in near:
            err = cls(reason, sensor=ch, file=self.path, frame=frame.label)
            handle(err, self.on_error, frame.issues, action)
        return bool(near)

    def _ref_frame_id(self) -> str:
        m, ch = self.mapping, self.reference_frame
        topic = m.cameras[ch]["image"] if ch in m.cameras else m.radars[ch]["points"]
        return self._bag.topics[topic].msgs[0].frame_id

    def _ego_pose(self, us: int, frame: Frame, sensor: str | None = None) -> np.ndarray:
        return self._bag.transforms.ego_pose(us, file=self.path, frame=frame.label, sensor=sensor)

    def _extrinsic(self, ch: str, frame_id: str, us: int, frame: Frame) -> np.ndarray:
        return self._bag.transforms.extrinsic(ch, frame_id, us, file=self.path, frame=frame.label)

    def _pick(self, trig: Trigger, frame: Frame) -> dict[str, list[MsgRef]]:
        """Per channel the messages this frame uses (cameras: one; radars: newest first)."""
        picks: dict[str, list[MsgRef]] = {}
        for ch in self.cameras:
            topic = self.mapping.cameras[ch]["image"]
            i = self._key_index(trig, frame, ch, topic, CAMERA_TOLERANCE_US)
            picks[ch] = [] if i is None else [self._bag.topics[topic].msgs[i]]
        for ch, spec in self.mapping.radars.items():
            tp = self._bag.topics[spec["points"]]
            i = self._key_index(trig, frame, ch, spec["points"], RADAR_TOLERANCE_US)
            picks[ch] = [] if i is None else [tp.msgs[j] for j in range(i, max(i - self.sweeps, -1), -1)]
        return picks

    def _key_index(self, trig: Trigger, frame: Frame, ch: str, topic: str, tol_us: int) -> int | None:
        """The index of channel `ch`'s keyframe message on `topic`: the one the trigger's keyframes name,
        else (no trigger keyframes) the nearest within `tol_us`. A channel the trigger's keyframes lack
        (no keyframe in the tables) gets its latest message at most MISSING_KEYFRAME_WINDOW_US before
        the frame, reported on it, as the folder source does; None when there is none."""
        times, us = self._bag.topics[topic].times, trig.us
        if ch in trig.keyframes or not trig.keyframes:
            i = nearest(times, trig.keyframes.get(ch, us))
            return None if i is None or abs(times[i] - us) > tol_us else i
        i = bisect.bisect_right(times, us) - 1
        if i < 0 or times[i] < us - MISSING_KEYFRAME_WINDOW_US:
            return None
        err = MissingRecordError(
            f"no keyframe message on {topic} for this sample; its message at {times[i]} us "
            f"({(times[i] - us) / 1e6:+.3f} s) used",
            sensor=ch,
            file=self.path,
            frame=frame.label,
        )
        handle(err, self.on_error, frame.issues, KEYFRAME_FALLBACK_ACTION)
        self._fallbacks.add(ch)
        return i

    def _payloads(self, picks: dict[str, list[MsgRef]], frame: Frame) -> dict[tuple[str, int, int], object]:
        """The picked messages by (channel, log time, stamp), read in one pass over their log-time
        window; a read that fails part way keeps what it read, and `_reread_error` says why."""
        logged = {(ch, m.log_ns) for ch, ms in picks.items() for m in ms}
        self._reread_error = "not found at its log time"
        if not logged:
            return {}
        topic_of = {self.mapping.cameras[ch]["image"]: ch for ch in self.cameras}
        topic_of.update({spec["points"]: ch for ch, spec in self.mapping.radars.items()})
        conns = [c for t in topic_of for c in self._bag.topics[t].conns]
        lo, hi = min(t for _, t in logged), max(t for _, t in logged)
        out = {}
        try:
            for conn, log_ns, raw in self._bag.reader.messages(connections=conns, start=lo, stop=hi + 1):
                ch = topic_of[conn.topic]
                if (ch, log_ns) in logged:
                    msg = self._bag.deser(raw, conn, log_ns)
                    out.setdefault((ch, log_ns, stamp_us(msg.header.stamp)), msg)
        except Exception as e:  # the storage changed or fails on a second read
            self._reread_error = f"{type(e).__name__}: {e}"
            log.warning("frame %s: re-reading its messages failed: %s", frame.label, e)
        return out

    def _camera(self, frame: Frame, ch: str, picks, payload) -> CameraRecord | None:
        spec = self.mapping.cameras[ch]
        if not picks[ch]:
            if self._bad_near(frame, ch, spec["image"], "camera zero-filled"):
                return None
            err = MissingRecordError(
                f"no image on {spec['image']} within {CAMERA_TOLERANCE_US / 1e6:.2f} s of "
                f"{frame.timestamp_us / 1e6:.6f} s",
                sensor=ch,
                file=self.path,
                frame=frame.label,
            )
            handle(err, self.on_error, frame.issues, "camera zero-filled")
            return None
        self._bad_near(frame, ch, spec["image"], "message not used; the nearest in-order image used")
        m = picks[ch][0]
        try:
            msg = self._payload(payload, ch, m, spec["image"], "image")
            info = self._info(self._bag.info_topics[ch], m, frame, ch)
            intrinsic = check_intrinsic(np.asarray(info.k, dtype=np.float64).reshape(3, 3), sensor=ch)
            sensor2ego = self._extrinsic(ch, m.frame_id, m.us, frame)
            pose = self._ego_pose(m.us, frame, ch)
            data = image_data(msg, spec["image"], m.us)
        except (InputError, CalibrationError) as err:
            handle(self._located(err, ch, frame), self.on_error, frame.issues, "camera zero-filled")
            return None
        w, h = int(info.width), int(info.height)
        return CameraRecord(
            channel=ch,
            path="",
            timestamp_us=m.us,
            intrinsic=intrinsic,
            sensor2ego=sensor2ego,
            ego2global=pose,
            image_size=(w, h) if w > 0 and h > 0 else None,
            data=data,
        )

    def _located(self, err: Exception, ch: str, frame: Frame) -> InputError:
        """An InputError of `err` (calib/'s CalibrationError converted) located at sensor and frame."""
        if not isinstance(err, InputError):
            err = CalibrationInputError.from_calib(err, file=self.path)
        return err.located(sensor=ch, file=self.path, frame=frame.label)

    def _payload(self, payload, ch: str, m: MsgRef, topic: str, what: str):
        msg = payload.get((ch, m.log_ns, m.us))
        if msg is None:
            raise CorruptFileError(
                f"{what} on {topic} at {m.us / 1e6:.6f} s could not be re-read ({self._reread_error})"
            )
        return msg

    def _info(self, topic: str, m: MsgRef, frame: Frame, ch: str):
        """The last CameraInfo at or before the image; else the first one, and the frame says so."""
        infos = self._bag.infos[topic]
        i = bisect.bisect_right([t for t, _ in infos], m.us) - 1
        if i < 0:
            err = MissingRecordError(
                f"no CameraInfo on {topic} at or before the image at {m.us / 1e6:.6f} s; the first one, "
                f"at {infos[0][0] / 1e6:.6f} s, used",
                sensor=ch,
                file=self.path,
                frame=frame.label,
                action="record CameraInfo from the first image on",
            )
            handle(err, self.on_error, frame.issues, "later CameraInfo used")
        return infos[max(i, 0)][1]

    def _radar(self, frame: Frame, ch: str, picks, payload) -> list[RadarSweepRecord]:
        spec = self.mapping.radars[ch]
        if not picks[ch]:
            if self._bad_near(frame, ch, spec["points"], "radar skipped"):
                return []
            err = MissingRecordError(
                f"no cloud on {spec['points']} within {RADAR_TOLERANCE_US / 1e6:.2f} s of "
                f"{frame.timestamp_us / 1e6:.6f} s",
                sensor=ch,
                file=self.path,
                frame=frame.label,
            )
            handle(err, self.on_error, frame.issues, "radar skipped")
            return []
        self._bad_near(frame, ch, spec["points"], "message not used; the in-order sweeps used")
        out = []
        for k, m in enumerate(picks[ch]):
            try:
                msg = self._payload(payload, ch, m, spec["points"], "cloud")
                out.append(
                    RadarSweepRecord(
                        channel=ch,
                        path="",
                        timestamp_us=m.us,
                        sensor2ego=self._extrinsic(ch, m.frame_id, m.us, frame),
                        ego2global=self._ego_pose(m.us, frame, ch),
                        is_key_frame=k == 0 and ch not in self._fallbacks,
                        data=radar_points(ch, spec, msg, m.us, self.path),
                    )
                )
            except (InputError, CalibrationError) as err:
                handle(self._located(err, ch, frame), self.on_error, frame.issues, "sweep skipped")
        return out


def FoxgloveSource(path: str | os.PathLike, mapping=None, **kwargs) -> RosbagSource:  # noqa: N802 - a reader class
    """The reader of `--format mcap-foxglove`: a RosbagSource that accepts only a Foxglove protobuf MCAP
    file (`NotFoxgloveMcapError` saying why, for anything else)."""
    return RosbagSource(path, mapping, foxglove=True, **kwargs)
