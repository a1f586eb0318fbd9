"""Foxglove protobuf MCAP files (foxglove.CompressedImage / RawImage / PointCloud / CameraCalibration /
FrameTransform(s)) as a recording, read through the ROS bag code (`pip install sparc-deploy[foxglove]`:
mcap, mcap-protobuf-support, foxglove-schemas-protobuf).

`FoxgloveIndex` is a `BagIndex` over an MCAP file whose channels carry protobuf messages of the
Foxglove schemas: each schema stands in for the ROS type of the same content (FOXGLOVE_TYPES), and
each decoded message is handed on as a view with the fields of that ROS type, so the topic mapping,
the tf tree, image and cloud decoding and frame assembly are the bag's. A file is taken for one when
`is_foxglove_mcap` says so (an .mcap file of another profile than ROS 2's): `--format rosbag2` reads
either, `--format mcap-foxglove` only a Foxglove file (`NotFoxgloveMcapError` otherwise, saying why).
Static transforms are those on the mapping's tf_static_topic (default /tf_static), as in a ROS bag;
a Foxglove file has no frame topic, so the first camera's images trigger the frames. A PointCloud
with a pose other than the identity is a CorruptFileError (its points are read in frame_id).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace as View

import numpy as np

from sparc.runtime.io.errors import CorruptFileError
from sparc.runtime.io.rosbag.errors import NotFoxgloveMcapError
from sparc.runtime.io.rosbag.index import BagIndex
from sparc.runtime.io.rosbag.msgs import RosUnavailableError

# Foxglove schema -> the ROS type whose content it carries (and whose fields its views have)
FOXGLOVE_TYPES = {
    "foxglove.CompressedImage": "sensor_msgs/msg/CompressedImage",
    "foxglove.RawImage": "sensor_msgs/msg/Image",
    "foxglove.PointCloud": "sensor_msgs/msg/PointCloud2",
    "foxglove.CameraCalibration": "sensor_msgs/msg/CameraInfo",
    "foxglove.FrameTransform": "tf2_msgs/msg/TFMessage",
    "foxglove.FrameTransforms": "tf2_msgs/msg/TFMessage",
}
# foxglove.PackedElementField.NumericType -> sensor_msgs/PointField datatype
NUMERIC_POINTFIELDS = {1: 2, 2: 1, 3: 4, 4: 3, 5: 6, 6: 5, 7: 7, 8: 8}


def is_foxglove_mcap(path: str) -> bool:
    """Whether `path` is one .mcap file (no rosbag2 metadata.yaml beside it) of another profile than
    ROS 2's (a Foxglove file: profile "" or "protobuf")."""
    return not_foxglove_reason(path) is None


def not_foxglove_reason(path: str) -> str | None:
    """Why `path` is not a Foxglove protobuf MCAP file (see is_foxglove_mcap), None when it is one."""
    p = Path(path)
    if not p.is_file() or p.suffix != ".mcap":
        return "it is not one .mcap file"
    if (p.parent / "metadata.yaml").exists():
        return "a rosbag2 metadata.yaml lies beside it (a ROS 2 bag)"
    try:
        from mcap.reader import make_reader
    except ImportError:
        return "the mcap package is not installed (pip install 'sparc-deploy[foxglove]')"
    try:
        with open(p, "rb") as f:
            profile = make_reader(f).get_header().profile
    except Exception as e:  # mcap's errors for a file that is not MCAP
        return f"it is not readable as MCAP ({type(e).__name__}: {e})"
    return "its MCAP profile is ros2 (a ROS 2 bag)" if profile == "ros2" else None


def require_foxglove_mcap(path: str) -> None:
    """NotFoxgloveMcapError naming the file and why, unless `path` is a Foxglove protobuf MCAP file."""
    reason = not_foxglove_reason(path)
    if reason is not None:
        raise NotFoxgloveMcapError(f"not a Foxglove protobuf MCAP file: {reason}", file=str(path))


@dataclass
class Connection:
    """One MCAP channel, shaped as the rosbags connection the bag code reads."""

    topic: str
    msgtype: str  # the ROS type the schema stands in for
    schema: str  # the Foxglove schema name


class FoxgloveReader:
    """An MCAP file's Foxglove channels with rosbags' Reader interface: connections, messages, close."""

    def __init__(self, path: Path) -> None:
        from mcap.reader import make_reader

        self._file = open(path, "rb")  # noqa: SIM115 - closed by close()
        self._reader = make_reader(self._file)
        try:
            summary = self._reader.get_summary()
        except Exception:  # mcap's errors for a footer that is not there
            summary = None
        if summary is None:
            self._file.close()
            raise ValueError("the file has no summary (no footer)")
        schemas = summary.schemas if summary else {}
        self.connections = []
        for ch in (summary.channels if summary else {}).values():
            name = schemas[ch.schema_id].name if ch.schema_id in schemas else ""
            if name in FOXGLOVE_TYPES:
                self.connections.append(Connection(ch.topic, FOXGLOVE_TYPES[name], name))
        if not self.connections:
            names = sorted({s.name for s in schemas.values()})
            self._file.close()
            raise NotFoxgloveMcapError(
                f"not a Foxglove protobuf MCAP file: no channel has a schema of {sorted(FOXGLOVE_TYPES)} "
                f"(its schemas: {names})",
                file=str(path),
            )

    def messages(self, connections=None, start: int | None = None, stop: int | None = None):
        """(connection, log time ns, raw bytes) in log-time order, `stop` exclusive as in rosbags."""
        conns = {c.topic: c for c in (connections or self.connections)}
        for _, channel, message in self._reader.iter_messages(
            topics=list(conns), starting_at=start, ending_before=stop
        ):
            yield conns[channel.topic], message.log_time, message.data

    def close(self) -> None:
        self._file.close()


class FoxgloveIndex(BagIndex):
    """A Foxglove protobuf MCAP file indexed as a bag (see the module docstring)."""

    def __init__(self, path: str, mapping, cameras: tuple[str, ...]) -> None:
        self.path, self.mapping, self.cameras = path, mapping, cameras
        self.reader = self._open()
        self._index()

    def _open(self) -> FoxgloveReader:
        try:
            importlib.import_module("foxglove_schemas_protobuf")
        except ImportError as e:
            raise RosUnavailableError(
                "Foxglove MCAP files need mcap and foxglove-schemas-protobuf: pip install 'sparc-deploy[foxglove]'"
            ) from e
        try:
            return FoxgloveReader(Path(self.path))
        except NotFoxgloveMcapError:
            raise
        except Exception as e:  # mcap's own errors for a file cut short or corrupt
            raise CorruptFileError(
                f"the Foxglove MCAP file cannot be opened ({e}): it is cut short (an interrupted recording "
                "or copy) or corrupt; recover it (mcap recover IN -o OUT) or re-copy it",
                file=self.path,
            ) from e

    def deser(self, raw: bytes, conn, log_ns: int):
        """Message `raw` as a view of its ROS type; CorruptFileError naming topic and log time."""
        name = conn.schema.split(".", 1)[1]
        try:
            cls = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)
            m = cls()
            m.ParseFromString(raw)
            return VIEWS[conn.schema](m)
        except (ValueError, TypeError, AttributeError) as e:
            raise CorruptFileError(
                f"message on {conn.topic} at log time {log_ns / 1e9:.6f} s cannot be decoded ({e})",
                file=self.path,
            ) from e
        except Exception as e:  # protobuf's DecodeError
            raise CorruptFileError(
                f"message on {conn.topic} at log time {log_ns / 1e9:.6f} s is not a {conn.schema} ({e})",
                file=self.path,
            ) from e


def _header(ts, frame_id: str) -> View:
    return View(stamp=View(sec=int(ts.seconds), nanosec=int(ts.nanos)), frame_id=str(frame_id))


def _bytes(data: bytes) -> np.ndarray:
    return np.frombuffer(data, dtype=np.uint8)


def _compressed(m) -> View:
    return View(header=_header(m.timestamp, m.frame_id), format=m.format, data=_bytes(m.data))


def _raw(m) -> View:
    h = _header(m.timestamp, m.frame_id)
    return View(
        header=h, height=m.height, width=m.width, encoding=m.encoding, step=m.step, data=_bytes(m.data)
    )


def _cloud(m) -> View:
    p, q = m.pose.position, m.pose.orientation
    if m.HasField("pose") and (
        [p.x, p.y, p.z] != [0, 0, 0] or [q.x, q.y, q.z, abs(q.w)] not in ([0, 0, 0, 1], [0, 0, 0, 0])
    ):
        raise ValueError(
            "a PointCloud pose other than the identity is not read; record the points in frame_id"
        )
    fields = [
        View(name=f.name, offset=f.offset, datatype=NUMERIC_POINTFIELDS.get(int(f.type), 0), count=1)
        for f in m.fields
    ]
    stride = int(m.point_stride)
    n = len(m.data) // stride if stride else 0
    return View(
        header=_header(m.timestamp, m.frame_id),
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=stride,
        row_step=stride * n,
        data=_bytes(m.data),
        is_dense=True,
    )


def _calibration(m) -> View:
    return View(header=_header(m.timestamp, m.frame_id), width=m.width, height=m.height, k=list(m.K))


def _transform(t) -> View:
    v, r = t.translation, t.rotation
    return View(
        header=_header(t.timestamp, t.parent_frame_id),
        child_frame_id=t.child_frame_id,
        transform=View(translation=View(x=v.x, y=v.y, z=v.z), rotation=View(x=r.x, y=r.y, z=r.z, w=r.w)),
    )


VIEWS = {  # Foxglove schema -> its message as a view of its ROS type
    "foxglove.CompressedImage": _compressed,
    "foxglove.RawImage": _raw,
    "foxglove.PointCloud": _cloud,
    "foxglove.CameraCalibration": _calibration,
    "foxglove.FrameTransform": lambda m: View(transforms=[_transform(m)]),
    "foxglove.FrameTransforms": lambda m: View(transforms=[_transform(t) for t in m.transforms]),
}
