"""Opening a ROS 2 bag and indexing it in one pass: per topic which sensor messages, at which stamps.

`BagIndex` keeps of each mapped image and cloud topic only the stamp, log time and frame_id of its
messages (the payloads are re-read per frame), and keeps whole what every frame needs: the transforms,
the CameraInfo messages (of every CameraInfo topic: a camera whose mapped info topic has none takes the
one whose frame_id is its images', as a Foxglove file's CameraCalibration) and the frame triggers. The frame triggers are the messages of the mapping's
`frame_topic` (std_msgs String, JSON {"timestamp", "scene", "sample_token"}, optional "scene_token" and
"keyframes" {channel: stamp}: what `sparc-convert` writes) when the bag has it, else the first camera's
images (one scene named after the bag). A sensor message whose stamp is not after the one logged before
it on its topic, or that cannot be decoded, is not indexed but noted as bad near its log time.
Storage file names in metadata.yaml must stay inside the bag folder (`guard.inside_root`: no `..`, no
absolute names, no symlinks out), checked before rosbags opens anything.
"""

from __future__ import annotations

import bisect
import json
import os
from dataclasses import dataclass, field
from pathlib import Path, PurePath

from sparc.runtime.io.errors import CorruptFileError, InputError, PathOutsideRootError, TimestampOrderError
from sparc.runtime.io.guard import MiB, check_file_size, inside_root
from sparc.runtime.io.rosbag.clouds import missing_fields
from sparc.runtime.io.rosbag.errors import MissingTransformError, TopicMappingError
from sparc.runtime.io.rosbag.mapping import TopicMapping
from sparc.runtime.io.rosbag.msgs import stamp_us, typestore
from sparc.runtime.io.rosbag.transforms import RigTransforms

IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
FRAME_TYPE = "std_msgs/msg/String"
MAX_METADATA_BYTES = 16 * MiB  # a bag's metadata.yaml: a few KB per topic and file


@dataclass
class MsgRef:
    """An indexed sensor message, found again at its log time."""

    us: int  # header stamp
    log_ns: int  # bag log time
    frame_id: str = ""


@dataclass
class Trigger:
    """What starts one frame: its time and the sample it is."""

    us: int
    scene: str
    scene_token: str
    sample_token: str
    keyframes: dict[str, int] = field(default_factory=dict)  # channel -> the keyframe message's stamp


@dataclass
class TopicIndex:
    name: str
    msgtype: str
    conns: list = field(default_factory=list)  # the rosbags connections of the topic
    msgs: list[MsgRef] = field(default_factory=list)  # in-order messages, by stamp once indexed
    times: list[int] = field(default_factory=list)  # the stamps of `msgs`
    last_us: int | None = None  # the stamp of the message logged last (out-of-order check)


class BagIndex:
    """An open ROS 2 bag (a rosbag2 directory, or one .mcap / .db3 file) indexed for `mapping`; raises
    for what leaves nothing to index (an unknown topic, no /tf, a storage unreadable or cut short)."""

    def __init__(self, path: str, mapping: TopicMapping, cameras: tuple[str, ...]) -> None:
        self.path, self.mapping = path, mapping
        self.cameras = cameras  # the model's cameras: without a frame topic the first one triggers
        self.store = typestore()
        self.reader = self._open()
        self._index()

    def close(self) -> None:
        self.reader.close()

    def deser(self, raw: bytes, conn, log_ns: int):
        """Message `raw` of connection `conn`; CorruptFileError naming topic and log time."""
        try:
            return self.store.deserialize_cdr(raw, conn.msgtype)
        except Exception as e:
            raise CorruptFileError(
                f"message on {conn.topic} at log time {log_ns / 1e9:.6f} s cannot be decoded ({e})",
                file=self.path,
            ) from e

    @property
    def notes(self) -> list[str]:
        """Transforms and CameraInfo logged out of stamp order, which are used in stamp order, and the
        CameraInfo topics found by frame_id."""
        out = self.transforms.notes(self.path) + list(self.info_notes)
        for topic, n in sorted(self.infos_reordered.items()):
            out.append(
                f"{self.path}: {n} CameraInfo message(s) on {topic} logged out of stamp order; used in stamp order"
            )
        return out

    # ------------------------------------------------------------------ open

    def _open(self):
        from rosbags.rosbag2 import Reader

        target = self._storage_target()
        try:
            reader = Reader(target)
            reader.open()
        except Exception as e:  # rosbags raises its own ReaderError and OSErrors
            raise CorruptFileError(_open_reason(target, e), file=self.path) from e
        return reader

    def _storage_target(self) -> Path:
        """What rosbags opens: the bag directory (its metadata.yaml's file names checked to stay inside
        it, nothing opened otherwise), or a lone .mcap / .db3 file without metadata.yaml beside it."""
        p = Path(self.path)
        if p.is_file() and p.suffix in (".mcap", ".db3"):
            if not (p.parent / "metadata.yaml").exists():
                return p
            p = p.parent  # a rosbag2 directory holds metadata.yaml beside its storage files
        if p.is_dir():
            try:
                for name in _storage_names(p):
                    inside_root(p, name)
                    inside_root(p, PurePath(name).name)  # the path rosbags opens
            except PathOutsideRootError as err:
                err.action = (
                    "fix relative_file_paths in the bag's metadata.yaml (names inside the bag folder)"
                )
                raise err.located(file=str(p / "metadata.yaml")) from None
        return p

    # ------------------------------------------------------------------ index

    def _index(self) -> None:
        m = self.mapping
        by_topic: dict[str, list] = {}
        for c in self.reader.connections:
            by_topic.setdefault(c.topic, []).append(c)
        self.bag_topics = {t: cs[0].msgtype for t, cs in by_topic.items()}  # every topic -> its type
        want = self._wanted_topics(by_topic)
        self.topics = {t: TopicIndex(t, want[t][0], by_topic.get(t, [])) for t in want}
        extra = [m.tf_static_topic] if m.tf_static_topic in by_topic else []
        has_frames = m.frame_topic is not None and m.frame_topic in by_topic
        if has_frames:
            extra.append(m.frame_topic)
        self.transforms = RigTransforms(m)
        self.infos: dict[str, list[tuple[int, object]]] = {}  # CameraInfo topic -> (stamp, msg) by stamp
        self.infos_reordered: dict[str, int] = {}  # CameraInfo topic -> messages logged out of stamp order
        self.first_cloud: dict[str, object] = {}  # cloud topic -> its first in-order cloud
        self.good_cloud: dict[str, object] = {}  # cloud topic -> its first cloud with every model field
        self.bad: dict[str, list[tuple[int, type, str]]] = {}  # topic -> (log us, error type, reason)
        self.triggers_read: list[Trigger] = []  # the frame topic's triggers, as logged
        extra += [t for t, ty in self.bag_topics.items() if ty == INFO_TYPE and t not in want]  # by frame_id
        self._read_all([c for t in (*want, *extra) for c in by_topic.get(t, [])])
        self.transforms.freeze()
        for tp in self.topics.values():
            tp.msgs.sort(key=lambda x: x.us)  # in log order but after a jump forward (_keep)
            tp.times = [x.us for x in tp.msgs]
        for lst in self.infos.values():
            lst.sort(key=lambda x: x[0])
        self.info_notes: list[str] = []  # cameras whose CameraInfo was found by frame_id
        self.info_topics = self._camera_info_topics()
        self.all_triggers = self.triggers_read if has_frames else self._camera_triggers()

    def _camera_info_topics(self) -> dict[str, str]:
        """Per mapped camera, its CameraInfo topic: the mapping's, or where that has none, the one topic
        whose CameraInfo (a Foxglove file's CameraCalibration) carries the images' frame_id."""
        out = {}
        for ch, spec in self.mapping.cameras.items():
            out[ch], images = spec["info"], self.topics[spec["image"]].msgs
            if self.infos.get(spec["info"]) or not images:
                continue
            frame_id = images[0].frame_id
            found = [t for t, lst in self.infos.items() if lst and str(lst[0][1].header.frame_id) == frame_id]
            if len(found) == 1:
                out[ch] = found[0]
                self.info_notes.append(
                    f"{self.path}: camera {ch}: no CameraInfo on {spec['info']}; the calibration on {found[0]} "
                    f"(frame_id {frame_id!r}, as its images) used"
                )
        return out

    def _wanted_topics(self, by_topic: dict[str, list]) -> dict[str, tuple[str, ...]]:
        """The mapping's topics and their accepted types; raises for a topic absent or of the wrong type
        (a CameraInfo topic may be absent: the source's checks name the camera and its first image)."""
        m = self.mapping
        want: dict[str, tuple[str, ...]] = {}
        for spec in m.cameras.values():
            want[spec["image"]] = IMAGE_TYPES
            want[spec["info"]] = (INFO_TYPE,)
        for spec in m.radars.values():
            want[spec["points"]] = (CLOUD_TYPE,)
        want[m.tf_topic] = (TF_TYPE,)
        infos = {spec["info"] for spec in m.cameras.values()}
        for topic, types in want.items():
            if topic not in by_topic:
                if topic == m.tf_topic:
                    raise MissingTransformError(
                        f"the bag has no {topic} topic (ego poses); its topics: {sorted(by_topic)}",
                        file=self.path,
                    )
                if topic in infos:
                    continue
                raise TopicMappingError(
                    f"topic {topic} of the mapping is not in the bag {self.path}; its topics: "
                    f"{sorted(by_topic)}"
                )
            if by_topic[topic][0].msgtype not in types:
                raise TopicMappingError(
                    f"topic {topic} carries {by_topic[topic][0].msgtype}, expected {' or '.join(types)}"
                )
        return {t: (by_topic[t][0].msgtype if t in by_topic else types[0],) for t, types in want.items()}

    def _read_all(self, conns: list) -> None:
        """One pass over the bag; a storage that fails part way raises naming the last message read."""
        last, count = "its first message", 0
        try:
            for conn, log_ns, raw in self.reader.messages(connections=conns):
                self._on_message(conn, log_ns, raw)
                last, count = f"{conn.topic} at log time {log_ns / 1e9:.6f} s", count + 1
        except InputError:
            raise
        except Exception as e:  # a truncated or corrupt storage file (rosbags, sqlite3, lz4/zstd errors)
            raise CorruptFileError(
                f"the bag cannot be read past {last} ({count} messages read): {type(e).__name__}: {e}",
                file=self.path,
                action="the storage file is cut short or corrupt: recover or re-copy it and rerun",
            ) from e

    def _on_message(self, conn, log_ns: int, raw: bytes) -> None:
        t = conn.topic
        if conn.msgtype in (CLOUD_TYPE, *IMAGE_TYPES):
            try:
                msg = self.deser(raw, conn, log_ns)
                us = stamp_us(msg.header.stamp)
            except CorruptFileError as err:  # one message: the frames logged near it are degraded
                self.bad.setdefault(t, []).append((log_ns // 1000, CorruptFileError, err.reason))
                return
            self._keep(t, MsgRef(us, log_ns, str(msg.header.frame_id)), msg)
            return
        msg = self.deser(raw, conn, log_ns)  # a transform, CameraInfo or frame trigger: needed whole
        if conn.msgtype == TF_TYPE:
            self.transforms.add(t, msg)
        elif conn.msgtype == FRAME_TYPE:
            self.triggers_read.append(_trigger(msg.data, t, log_ns, self.path))
        else:
            infos, us = self.infos.setdefault(t, []), stamp_us(msg.header.stamp)
            if infos and us < infos[-1][0]:
                self.infos_reordered[t] = self.infos_reordered.get(t, 0) + 1
            infos.append((us, msg))

    def _keep(self, topic: str, x: MsgRef, msg) -> None:
        """Indexes a sensor message; one whose stamp is not after the one logged before it on its topic
        (out of order, or a duplicate) is not used, and the frames logged near it say so."""
        tp = self.topics[topic]
        prev, tp.last_us = tp.last_us, x.us
        if prev is not None and x.us <= prev:
            what = "cloud" if tp.msgtype == CLOUD_TYPE else "image"
            reason = (
                f"{what} on {topic} logged at {x.log_ns / 1e9:.6f} s has stamp {x.us / 1e6:.6f} s, not after "
                f"the previous {what}'s {prev / 1e6:.6f} s (out of order; not used)"
            )
            self.bad.setdefault(topic, []).append((x.log_ns // 1000, TimestampOrderError, reason))
            return
        tp.msgs.append(x)
        if tp.msgtype == CLOUD_TYPE:
            self.first_cloud.setdefault(topic, msg)
            if topic not in self.good_cloud and not missing_fields(self._radar_spec(topic), msg):
                self.good_cloud[topic] = msg

    def _radar_spec(self, topic: str) -> dict:
        return next(s for s in self.mapping.radars.values() if s["points"] == topic)

    def _camera_triggers(self) -> list[Trigger]:
        """Without a frame topic, every (in-order) image of the first camera triggers a frame."""
        m = self.mapping
        if self.cameras[0] not in m.cameras:
            raise TopicMappingError(f"the first camera {self.cameras[0]} is not in the mapping")
        name = Path(self.path).stem
        return [
            Trigger(x.us, name, name, f"{name}_{x.us}")
            for x in self.topics[m.cameras[self.cameras[0]]["image"]].msgs
        ]


def _storage_names(bag: Path) -> list:
    """The storage file names a bag directory's metadata.yaml lists (metadata.yaml itself must stay in
    the folder); [] when it cannot be read as such (rosbags then reports what is wrong)."""
    import yaml

    meta = inside_root(bag, "metadata.yaml")
    if not os.path.exists(meta):
        return []
    check_file_size(meta, MAX_METADATA_BYTES, "bag metadata")
    try:
        with open(meta, encoding="utf-8") as f:
            doc = yaml.safe_load(f)
        names = doc["rosbag2_bagfile_information"]["relative_file_paths"]
    except Exception:  # unreadable or malformed: rosbags' own error names it
        return []
    if not isinstance(names, list):
        return []
    return [n if isinstance(n, str) else repr(n) for n in names]


def _open_reason(target: Path, e: Exception) -> str:
    """Why rosbags could not open the bag, with what to do for a storage file cut short."""
    text = str(e)
    if "malformed" in text or "not a database" in text:
        return f"the sqlite3 storage under {target} is corrupt or cut short ({text}); re-copy or re-record it"
    if "end magic" in text or "seems to be empty" in text:
        return (
            f"the MCAP storage under {target} ends without its footer: the file is cut short (an interrupted "
            f"recording or copy) ({text}); recover it (mcap recover IN -o OUT, then ros2 bag reindex) or "
            f"re-copy it"
        )
    return f"cannot open the ROS 2 bag ({text})"


def _trigger(data, topic: str, log_ns: int, path: str) -> Trigger:
    """A frame trigger from its JSON (see the module docstring); CorruptFileError naming topic and time."""
    try:
        doc = json.loads(data)
        return Trigger(
            int(doc["timestamp"]),
            str(doc["scene"]),
            str(doc.get("scene_token", doc["scene"])),
            str(doc["sample_token"]),
            {str(k): int(v) for k, v in (doc.get("keyframes") or {}).items()},
        )
    except (ValueError, TypeError, KeyError, AttributeError, RecursionError) as e:
        raise CorruptFileError(
            f"frame trigger on {topic} at log time {log_ns / 1e9:.6f} s is not JSON with timestamp, scene "
            f"and sample_token ({type(e).__name__}: {e})",
            file=path,
        ) from e


def nearest(times: list[int], us: int) -> int | None:
    """The index of the stamp in sorted `times` nearest `us` (the earlier on a tie); None when empty."""
    if not times:
        return None
    i = bisect.bisect_left(times, us)
    if i == 0:
        return 0
    if i == len(times):
        return i - 1
    return i if times[i] - us < us - times[i - 1] else i - 1
