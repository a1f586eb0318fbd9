"""`sparc-run --foxglove [HOST:]PORT`: a live Foxglove view of a run (foxglove-sdk's WebSocket server).

Channels (protobuf Foxglove schemas unless said otherwise), each message at its sensor's own stamp:

- /sparc/camera/<CHANNEL>/image (foxglove.CompressedImage, frame_id <CHANNEL>): the recorded JPEG/PNG bytes
  as they are (a live array image is JPEG-encoded once);
- /sparc/camera/<CHANNEL>/calibration (foxglove.CameraCalibration, frame_id <CHANNEL>): the image's
  intrinsics K (and P = [K | 0]), width and height, so the 3D panel draws the camera's frustum and an
  image panel projects the 3D scene onto it;
- /sparc/camera/<CHANNEL>/annotations (foxglove.ImageAnnotations): per shown box its 12 projected edges (a
  LINE_LIST in its class colour, clipped in front of the camera as in the PNG renders) and a label;
- /sparc/radar (foxglove.PointCloud, frame_id map): every radar point the model gets (all sweeps), fields
  x y z rcs radial_velocity (float32); radial_velocity is the ego-motion-compensated radial speed in m/s
  (negative: approaching), which the layout colours on the turbo map over +-VELOCITY_RANGE;
- /sparc/detections (foxglove.SceneUpdate, frame_id map): a deletion of every entity, then per shown box an
  entity "det-<i>" (i: the box's index in the frame's results) with a cube in its class colour, a velocity
  arrow (length = m/s) and a label "<class> <score>";
- /sparc/tracks (foxglove.SceneUpdate, with tracking): per track an entity "track-<id>" labelled
  "#<id> <class> <score>";
- /tf (foxglove.FrameTransforms): map -> base_link (the frame's ego pose), base_link -> each camera and radar;
- /sparc/status (JSON, schema STATUS_SCHEMA): per frame its index, status, reasons, memory, box counts,
  the stages timed so far in ms (read ... write; the live stage itself is not done yet) and, under
  --realtime, its age and skipped frames; Foxglove's Plot panel plots e.g. /sparc/status.stages_ms.fusion_decoder.

Shown boxes: score at least `min_score` (the results file keeps every box); the threshold is in the
server's name and in every box channel's metadata ("score_threshold"). A client that connects late sees
the run from then on; add() never waits for a client: the SDK queues `backlog` messages per client and
drops the oldest for one that does not keep up (or has gone).

    with FoxgloveSink(FoxgloveConfig(port=8765), det.config.camera_names, timings=det.timings) as live:
        for dets in det.run(frames, sinks=[live]): ...

The layout file for the Foxglove app is runtime/viz/foxglove_layout.json (docs/architecture.md).
Needs `pip install 'sparc-deploy[live]'` (foxglove-sdk; no torch).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sparc.calib import matrix_to_quat
from sparc.runtime.errors import SparcRuntimeError
from sparc.runtime.preprocess.camera import jpeg_size
from sparc.runtime.viz.render import (
    CLASS_BGR,
    MIN_SCORE,
    VELOCITY_RANGE,
    box_corners,
    boxes_of,
    camera_segments,
)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
LAYOUT_PATH = Path(__file__).with_name("foxglove_layout.json")
DETECTIONS_TOPIC = "/sparc/detections"
TRACKS_TOPIC = "/sparc/tracks"
RADAR_TOPIC = "/sparc/radar"
TF_TOPIC = "/tf"
STATUS_TOPIC = "/sparc/status"
RADAR_FIELDS = ("x", "y", "z", "rcs", "radial_velocity")  # the point cloud's float32 fields, in order
SUBSCRIBE_SETTLE_S = 0.25  # after a client's first subscription, the time its others get to arrive
SPAN_LOOKBACK = 256  # latest stage spans searched for the current frame's (a few frames' worth)
_GREY = (200, 200, 200)
STATUS_SCHEMA = {
    "type": "object",
    "title": "sparc.FrameStatus",
    "properties": {
        "frame": {"type": "integer"},
        "scene": {"type": "string"},
        "sample_token": {"type": "string"},
        "status": {"type": "string", "enum": ["ok", "degraded", "failed"]},
        "reasons": {"type": "array", "items": {"type": "string"}},
        "memory": {"type": "string"},
        "boxes": {"type": "integer"},
        "boxes_shown": {"type": "integer"},
        "score_threshold": {"type": "number"},
        "stages_ms": {"type": "object", "additionalProperties": {"type": "number"}},
        "realtime": {"type": "object"},
    },
}


class FoxgloveError(SparcRuntimeError, ValueError):
    """The live view cannot start: foxglove-sdk missing, a bad address, or a port in use."""


@dataclass(frozen=True)
class FoxgloveConfig:
    """Where the live view listens and what it shows."""

    host: str = DEFAULT_HOST  # 127.0.0.1: this machine only; 0.0.0.0 for every interface
    port: int = DEFAULT_PORT  # 0: a free port (FoxgloveSink.port after open())
    min_score: float = MIN_SCORE  # boxes shown: score at least this
    # before the first frame, wait up to this long for a client to subscribe (0: never wait)
    wait_for_client_s: float = 0.0
    backlog: int = 256  # messages queued per client; the oldest is dropped for a client that lags
    # after the last frame the server stays up this long, so that clients get what is still queued
    linger_s: float = 1.0
    map_frame: str = "map"
    base_frame: str = "base_link"


def parse_address(text: str) -> tuple[str, int]:
    """ "[HOST:]PORT" -> (host, port); HOST defaults to 127.0.0.1."""
    host, sep, port = str(text).rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535:
        raise FoxgloveError(f"--foxglove {text!r}: use [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765")
    return (host if sep and host else DEFAULT_HOST), number


def _fg():
    """foxglove-sdk's modules (imported on first use: the extra is optional)."""
    try:
        import foxglove
        from foxglove import channels, messages
    except ImportError as e:
        raise FoxgloveError(
            f"the live view needs foxglove-sdk ({e}): pip install 'sparc-deploy[live]'"
        ) from e
    return foxglove, channels, messages


# --- message builders ------------------------------------------------------------------------------
def _stamp(m, us: int):
    return m.Timestamp(int(us) // 1_000_000, (int(us) % 1_000_000) * 1000)


def _rgba(m, name: str, a: float = 1.0):
    b, g, r = CLASS_BGR.get(str(name), _GREY)
    return m.Color(r=r / 255, g=g / 255, b=b / 255, a=a)


def _quat(m, wxyz):
    w, x, y, z = (float(v) for v in wxyz)
    return m.Quaternion(x=x, y=y, z=z, w=w)


def _pose(m, xyz, wxyz):
    return m.Pose(
        position=m.Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])), orientation=_quat(m, wxyz)
    )


def frame_transforms(m, frame, cfg: FoxgloveConfig):
    """FrameTransforms: map -> base_link (the ego pose), base_link -> every sensor of the frame."""

    def tf(us, parent, child, mat):
        return m.FrameTransform(
            timestamp=_stamp(m, us),
            parent_frame_id=parent,
            child_frame_id=child,
            translation=m.Vector3(x=float(mat[0, 3]), y=float(mat[1, 3]), z=float(mat[2, 3])),
            rotation=_quat(m, matrix_to_quat(mat[:3, :3])),
        )

    us = frame.timestamp_us
    out = [tf(us, cfg.map_frame, cfg.base_frame, frame.ego2global)]
    sensors = {r.channel: r.sensor2ego for r in [*frame.cameras, *frame.radars] if r is not None}
    out += [tf(us, cfg.base_frame, ch, mat) for ch, mat in sorted(sensors.items())]
    return m.FrameTransforms(transforms=out)


def _box_entity(m, ident: str, box: dict, name: str, label: str, us: int, frame_id: str):
    """A SceneEntity: the box's cube (x along its heading: length), velocity arrow and label."""
    (x, y, z), (w, length, h) = box["translation"], box["size"]
    vx, vy = (float(v) for v in box.get("velocity", (0.0, 0.0))[:2])
    heading = np.arctan2(vy, vx)
    arrow_q = (np.cos(heading / 2), 0.0, 0.0, np.sin(heading / 2))  # yaw about z
    return m.SceneEntity(
        timestamp=_stamp(m, us),
        frame_id=frame_id,
        id=ident,
        cubes=[
            m.CubePrimitive(
                pose=_pose(m, (x, y, z), box["rotation"]),
                size=m.Vector3(x=float(length), y=float(w), z=float(h)),
                color=_rgba(m, name, 0.5),
            )
        ],
        arrows=[
            m.ArrowPrimitive(
                pose=_pose(m, (x, y, z), arrow_q),
                shaft_length=float(np.hypot(vx, vy)),
                shaft_diameter=0.1,
                head_length=0.3,
                head_diameter=0.25,
                color=_rgba(m, name),
            )
        ],
        texts=[
            m.TextPrimitive(
                pose=_pose(m, (x, y, z + h / 2 + 0.5), (1.0, 0.0, 0.0, 0.0)),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=_rgba(m, name),
                text=label,
            )
        ],
    )


def scene_update(m, us: int, entities: list, frame_id: str):
    """SceneUpdate: every entity of the previous frame deleted, then this frame's."""
    gone = m.SceneEntityDeletion(timestamp=_stamp(m, us), type=m.SceneEntityDeletionType.All)
    return m.SceneUpdate(deletions=[gone], entities=entities)


def detection_entities(m, us: int, rows: list[tuple[int, dict]], frame_id: str) -> list:
    """Entities "det-<i>" of the shown submission boxes (i: index in the frame's results)."""
    return [
        _box_entity(
            m,
            f"det-{i}",
            b,
            b["detection_name"],
            f"{b['detection_name']} {b['detection_score']:.2f}",
            us,
            frame_id,
        )
        for i, b in rows
    ]


def track_entities(m, us: int, tracks: list[dict], frame_id: str) -> list:
    """Entities "track-<id>" of the frame's tracks, labelled with the track id."""
    return [
        _box_entity(
            m,
            f"track-{t['tracking_id']}",
            t,
            t["tracking_name"],
            f"#{t['tracking_id']} {t['tracking_name']} {t['tracking_score']:.2f}",
            us,
            frame_id,
        )
        for t in tracks
    ]


def image_annotations(m, cam, rows: list[tuple[int, dict]]):
    """ImageAnnotations of one camera: per box that projects into it, its edges and a label."""
    us, points, texts = cam.timestamp_us, [], []
    if rows:
        boxes = boxes_of([b for _, b in rows])
        for b, corners in zip((b for _, b in rows), box_corners(boxes)):  # corners (8, 3) global
            segs = np.clip(camera_segments(corners, cam), -1e4, 1e4)  # (k, 2, 2) pixels
            if not len(segs):
                continue
            name = b["detection_name"]
            pts = [m.Point2(x=float(u), y=float(v)) for u, v in segs.reshape(-1, 2)]
            points.append(
                m.PointsAnnotation(
                    timestamp=_stamp(m, us),
                    type=m.PointsAnnotationType.LineList,
                    points=pts,
                    outline_color=_rgba(m, name),
                    thickness=2.0,
                )
            )
            top = segs.reshape(-1, 2)[np.argmin(segs.reshape(-1, 2)[:, 1])]
            texts.append(
                m.TextAnnotation(
                    timestamp=_stamp(m, us),
                    position=m.Point2(x=float(top[0]), y=float(top[1]) - 4.0),
                    text=f"{name} {b['detection_score']:.2f}",
                    font_size=14.0,
                    text_color=_rgba(m, name),
                    background_color=m.Color(r=0.0, g=0.0, b=0.0, a=0.5),
                )
            )
    return m.ImageAnnotations(timestamp=_stamp(m, us), points=points, texts=texts)


def compressed_image(m, cam):
    """The camera's image as recorded (JPEG/PNG bytes), a live array JPEG-encoded; None without one."""
    data = cam.data
    if isinstance(data, np.ndarray):
        ok, buf = cv2.imencode(".jpg", data)
        data = buf.tobytes() if ok else None
    if not isinstance(data, (bytes, bytearray)):
        return None
    fmt = "png" if bytes(data[:4]) == b"\x89PNG" else "jpeg"
    return m.CompressedImage(
        timestamp=_stamp(m, cam.timestamp_us), frame_id=cam.channel, data=bytes(data), format=fmt
    )


def camera_calibration(m, cam):
    """The camera's CameraCalibration (K, P = [K | 0], no distortion: the model reads rectified images)
    at the size of the image published with it; None when that size is unknown or is not the recorded
    one (the recorded intrinsics do not fit that image: the frame report names the camera)."""
    size = image_size_of(cam.data)
    if size is None or (cam.image_size is not None and tuple(cam.image_size) != size):
        return None
    k = np.asarray(cam.intrinsic, dtype=np.float64)  # (3, 3)
    p = np.concatenate([k, np.zeros((3, 1))], axis=1)  # (3, 4)
    return m.CameraCalibration(
        timestamp=_stamp(m, cam.timestamp_us),
        frame_id=cam.channel,
        width=size[0],
        height=size[1],
        distortion_model="",
        D=[],
        K=[float(v) for v in k.ravel()],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[float(v) for v in p.ravel()],
    )


def image_size_of(data) -> tuple[int, int] | None:
    """(w, h) of a camera record's image: a BGR array's shape, a JPEG's header, or a PNG decoded."""
    if isinstance(data, np.ndarray):
        return (int(data.shape[1]), int(data.shape[0])) if data.ndim >= 2 else None  # (h, w[, 3])
    if not isinstance(data, (bytes, bytearray)):
        return None
    size = jpeg_size(bytes(data))
    if size is None:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        size = None if img is None else (int(img.shape[1]), int(img.shape[0]))
    return size


def radar_points(frame) -> np.ndarray:
    """(n, 5) float32 x y z (global) rcs radial_velocity of every radar point the model gets."""
    from sparc.runtime.preprocess.radar import RadarPreprocessor

    if not frame.radars:
        return np.zeros((0, len(RADAR_FIELDS)), np.float32)
    pre = RadarPreprocessor(1, (-1e9, -1e9, -1e9, 1e9, 1e9, 1e9), on_error="degrade")
    feats = pre.accumulate(frame).feats  # (n, 7): x y z rcs vx_comp vy_comp dt, reference frame
    xy, v = feats[:, :2], feats[:, 4:6]
    radial = (xy * v).sum(1) / np.maximum(np.linalg.norm(xy, axis=1), 1e-6)  # (n,)
    r2g = frame.ref2global
    xyz = feats[:, :3] @ r2g[:3, :3].T + r2g[:3, 3]  # (n, 3) global
    return np.column_stack([xyz, feats[:, 3], radial]).astype(np.float32)


def point_cloud(m, us: int, points: np.ndarray, frame_id: str):
    """PointCloud of (n, 5) float32 rows in RADAR_FIELDS order."""
    f32 = m.PackedElementFieldNumericType.Float32
    fields = [m.PackedElementField(name=n, offset=4 * i, type=f32) for i, n in enumerate(RADAR_FIELDS)]
    return m.PointCloud(
        timestamp=_stamp(m, us),
        frame_id=frame_id,
        pose=_pose(m, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
        point_stride=4 * len(RADAR_FIELDS),
        fields=fields,
        data=np.ascontiguousarray(points, np.float32).tobytes(),
    )


# --- the sink --------------------------------------------------------------------------------------
class _Listener:
    """Notes a client's first subscription (wait_for_client_s)."""

    def __init__(self) -> None:
        self.subscribed = threading.Event()

    def on_subscribe(self, client, channel) -> None:
        self.subscribed.set()


class FoxgloveSink:
    """A run's sink (stage "live") publishing every frame to a Foxglove WebSocket server (module docstring).

    camera_names: the rig's cameras (their channels are advertised at open(), so a client can subscribe
    before the first frame). timings: the run's Timings (the status channel's stages_ms); replay: a
    RealtimeReplay (the status channel's realtime block)."""

    stage = "live"

    def __init__(self, config: FoxgloveConfig | None = None, camera_names=(), *, timings=None, replay=None):
        self.config = config or FoxgloveConfig()
        self.camera_names = tuple(camera_names)
        self.timings, self.replay = timings, replay
        self.server = None
        self.frames_published = 0
        self._ch: dict[str, object] = {}
        self._listener = _Listener()

    @property
    def name(self) -> str:
        """The server's name, as a Foxglove client shows it: says which boxes are shown."""
        return f"sparc-run live (boxes with score >= {self.config.min_score:g})"

    @property
    def port(self) -> int:
        if self.server is None:
            raise FoxgloveError("the live view is not open: call open() (or use it as a context manager)")
        return int(self.server.port)

    def open(self) -> FoxgloveSink:
        foxglove, _, _ = _fg()
        self._context = foxglove.Context()
        cfg = self.config
        try:
            self.server = foxglove.start_server(
                name=self.name,
                host=cfg.host,
                port=cfg.port,
                context=self._context,
                server_listener=self._listener,
                message_backlog_size=cfg.backlog,
            )
        except Exception as e:  # the SDK raises its own error types for a bad host or a busy port
            raise FoxgloveError(
                f"--foxglove {cfg.host}:{cfg.port}: cannot listen ({e}); try another port"
            ) from e
        self._channels()
        self._wait_for_client()
        return self

    def _channels(self) -> None:
        foxglove, C, _ = _fg()
        ctx, meta = self._context, {"score_threshold": f"{self.config.min_score:g}"}
        radar_meta = {"color_field": "radial_velocity", "color_range_m_s": f"{VELOCITY_RANGE:g}"}
        ch = {
            TF_TOPIC: C.FrameTransformsChannel(TF_TOPIC, context=ctx),
            RADAR_TOPIC: C.PointCloudChannel(RADAR_TOPIC, metadata=radar_meta, context=ctx),
            DETECTIONS_TOPIC: C.SceneUpdateChannel(DETECTIONS_TOPIC, metadata=meta, context=ctx),
            TRACKS_TOPIC: C.SceneUpdateChannel(TRACKS_TOPIC, metadata=meta, context=ctx),
        }
        for cam in self.camera_names:
            ch[image_topic(cam)] = C.CompressedImageChannel(image_topic(cam), context=ctx)
            ch[calibration_topic(cam)] = C.CameraCalibrationChannel(calibration_topic(cam), context=ctx)
            ch[annotations_topic(cam)] = C.ImageAnnotationsChannel(
                annotations_topic(cam), metadata=meta, context=ctx
            )
        schema = foxglove.Schema(
            name="sparc.FrameStatus", encoding="jsonschema", data=json.dumps(STATUS_SCHEMA).encode()
        )
        ch[STATUS_TOPIC] = foxglove.Channel(STATUS_TOPIC, schema=schema, message_encoding="json", context=ctx)
        self._ch = ch

    def _wait_for_client(self) -> None:
        """Up to wait_for_client_s for a first subscription, then SUBSCRIBE_SETTLE_S for the others."""
        if self.config.wait_for_client_s > 0 and self._listener.subscribed.wait(
            self.config.wait_for_client_s
        ):
            time.sleep(SUBSCRIBE_SETTLE_S)

    def add(self, frame, detections) -> None:
        """The sink call: the frame's transforms, images, radar, boxes (and tracks) and status."""
        if self.server is None:
            raise FoxgloveError("FoxgloveSink.add() before open()")
        _, _, m = _fg()
        us, ns = int(frame.timestamp_us), int(frame.timestamp_us) * 1000
        shown = [
            (i, b)
            for i, b in enumerate(detections.to_nuscenes())
            if b["detection_score"] >= self.config.min_score
        ]
        if getattr(frame, "error", None) is None:
            self._ch[TF_TOPIC].log(frame_transforms(m, frame, self.config), log_time=ns)
            self._sensors(m, frame, shown)
        mf = self.config.map_frame
        self._ch[DETECTIONS_TOPIC].log(
            scene_update(m, us, detection_entities(m, us, shown, mf), mf), log_time=ns
        )
        if detections.tracks is not None:
            tracks = track_entities(m, us, detections.tracks, mf)
            self._ch[TRACKS_TOPIC].log(scene_update(m, us, tracks, mf), log_time=ns)
        self._ch[STATUS_TOPIC].log(self.status(detections, len(shown)), log_time=ns)
        self.frames_published += 1

    def _sensors(self, m, frame, shown: list[tuple[int, dict]]) -> None:
        for cam in frame.cameras:
            if cam is None or image_topic(cam.channel) not in self._ch:
                continue
            image = compressed_image(m, cam)
            if image is not None:
                self._ch[image_topic(cam.channel)].log(image, log_time=int(cam.timestamp_us) * 1000)
            calibration = camera_calibration(m, cam)
            if calibration is not None:
                self._ch[calibration_topic(cam.channel)].log(
                    calibration, log_time=int(cam.timestamp_us) * 1000
                )
            self._ch[annotations_topic(cam.channel)].log(
                image_annotations(m, cam, shown), log_time=int(cam.timestamp_us) * 1000
            )
        points = radar_points(frame)
        us = int(frame.timestamp_us)
        self._ch[RADAR_TOPIC].log(point_cloud(m, us, points, self.config.map_frame), log_time=us * 1000)

    def status(self, detections, shown: int) -> dict:
        """The /sparc/status message of a frame."""
        out = {
            "frame": int(detections.index),
            "scene": detections.scene,
            "sample_token": detections.sample_token,
            "status": detections.status.value,
            "reasons": list(detections.reasons),
            "memory": detections.memory,
            "boxes": len(detections.scores),
            "boxes_shown": shown,
            "score_threshold": self.config.min_score,
            "stages_ms": self._stages_ms(int(detections.index)),
        }
        if self.replay is not None:
            out["realtime"] = self._realtime(detections.sample_token)
        return out

    def _stages_ms(self, index: int) -> dict[str, float]:
        """The stages of frame `index` timed so far (ms), from the latest spans of the run's Timings."""
        if self.timings is None:
            return {}
        out: dict[str, float] = {}
        for s in list(self.timings.spans[-SPAN_LOOKBACK:]):
            if s.frame == index:
                out[s.stage] = round(out.get(s.stage, 0.0) + s.duration * 1e3, 3)
        return out

    def _realtime(self, token: str) -> dict:
        """The frame's age on the replay clock (now minus when it became available) and skips."""
        rec = next((f for f in reversed(self.replay.frames) if f.sample_token == token), None)
        if rec is None:
            return {}
        return {
            "age_ms": round((self.replay.clock.now() - rec.available_s) * 1e3, 3),
            "skipped_before": rec.skipped_before,
            "skipped_total": len(self.replay.skipped),
        }

    def close(self) -> None:
        """Stops the server, after linger_s when a frame was published."""
        if self.server is not None:
            if self.frames_published and self.config.linger_s > 0:
                time.sleep(self.config.linger_s)
            self.server.stop()
            self.server = None

    def __enter__(self) -> FoxgloveSink:
        return self.open() if self.server is None else self

    def __exit__(self, *exc) -> None:
        self.close()


def image_topic(channel: str) -> str:
    return f"/sparc/camera/{channel}/image"


def annotations_topic(channel: str) -> str:
    return f"/sparc/camera/{channel}/annotations"


def calibration_topic(channel: str) -> str:
    return f"/sparc/camera/{channel}/calibration"
