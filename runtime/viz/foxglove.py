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

from sparc.runtime.errors import SparcRuntimeError
from sparc.runtime.viz.foxglove_messages import (
    camera_calibration,
    compressed_image,
    detection_entities,
    frame_transforms,
    image_annotations,
    point_cloud,
    radar_points,
    scene_update,
    track_entities,
)
from sparc.runtime.viz.render import MIN_SCORE, VELOCITY_RANGE

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
LAYOUT_PATH = Path(__file__).with_name("foxglove_layout.json")
DETECTIONS_TOPIC = "/sparc/detections"
TRACKS_TOPIC = "/sparc/tracks"
RADAR_TOPIC = "/sparc/radar"
TF_TOPIC = "/tf"
STATUS_TOPIC = "/sparc/status"
SUBSCRIBE_SETTLE_S = 0.25  # after a client's first subscription, the time its others get to arrive
SPAN_LOOKBACK = 256  # latest stage spans searched for the current frame's (a few frames' worth)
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
            self._ch[TF_TOPIC].log(
                frame_transforms(m, frame, self.config.map_frame, self.config.base_frame), log_time=ns
            )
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
