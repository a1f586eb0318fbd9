"""sparc-run --foxglove: a WebSocket client written here (subprotocol foxglove.sdk.v1) subscribes to every
channel the server advertises and decodes each message with the schema the server sent (protobuf
FileDescriptorSets, JSON), during a run of the stand-in export on the generated recording."""

from __future__ import annotations

import base64
import json
import socket
import struct
import threading
import time
from collections import defaultdict

import cv2
import numpy as np
import pytest

pytest.importorskip("foxglove")
websockets_sync = pytest.importorskip("websockets.sync.client")

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402

from sparc.runtime.apps.report import EXIT_OK  # noqa: E402
from sparc.runtime.apps.run import main  # noqa: E402
from sparc.runtime.viz.foxglove import (  # noqa: E402
    DETECTIONS_TOPIC,
    LAYOUT_PATH,
    RADAR_TOPIC,
    STATUS_TOPIC,
    TF_TOPIC,
    TRACKS_TOPIC,
    FoxgloveConfig,
    FoxgloveError,
    FoxgloveSink,
    annotations_topic,
    calibration_topic,
    image_topic,
    parse_address,
)
from sparc.runtime.viz.foxglove_messages import RADAR_FIELDS  # noqa: E402
from sparc.synth.rig import IMAGE_H, IMAGE_W  # noqa: E402

MIN_SCORE = 0.3
SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # binary opcode of a message: u32 subscription id, u64 log time, payload


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _decoder(channel: dict):
    """payload bytes -> message, from the channel's advertised schema."""
    if channel["encoding"] == "json":
        return json.loads
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"])).file
    pool = descriptor_pool.DescriptorPool()
    for f in files:  # dependencies first, as a FileDescriptorSet lists them
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"])).FromString


class Client:
    """Connects (retrying until the server is up), subscribes to every channel, decodes every message
    into `messages[topic]` until the server closes the connection."""

    def __init__(self, port: int, timeout_s: float = 60.0):
        self.port, self.timeout_s = port, timeout_s
        self.server_info: dict = {}
        self.channels: dict[int, dict] = {}
        self.messages: dict[str, list] = defaultdict(list)
        self._subs: dict[int, dict] = {}
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _connect(self):
        deadline = time.monotonic() + self.timeout_s
        while True:
            try:
                return websockets_sync.connect(
                    f"ws://127.0.0.1:{self.port}", subprotocols=[SUBPROTOCOL], max_size=None
                )
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    def _run(self) -> None:
        with self._connect() as ws:
            for raw in ws:  # ends when the server closes
                if isinstance(raw, str):
                    self._control(ws, json.loads(raw))
                elif raw[0] == MESSAGE_DATA:
                    sub, _ = struct.unpack_from("<IQ", raw, 1)
                    ch = self._subs[sub]
                    self.messages[ch["topic"]].append(ch["decode"](raw[13:]))

    def _control(self, ws, op: dict) -> None:
        if op["op"] == "serverInfo":
            self.server_info = op
        elif op["op"] == "advertise":
            subs = []
            for ch in op["channels"]:
                self.channels[ch["id"]] = ch
                sub = len(self._subs) + 1
                self._subs[sub] = {**ch, "decode": _decoder(ch)}
                subs.append({"id": sub, "channelId": ch["id"]})
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def metadata(self, topic: str) -> dict:
        return next(ch.get("metadata", {}) for ch in self.channels.values() if ch["topic"] == topic)


@pytest.fixture(scope="module")
def live(dummy_export, small_recording, tmp_path_factory):
    """One sparc-run --foxglove --track of the stand-in export, watched by a Client from the start."""
    out, port = tmp_path_factory.mktemp("foxglove"), _free_port()
    client = Client(port)
    client.thread.start()
    argv = [str(dummy_export), "--data", str(small_recording), "--version", "v1.0-mini"]
    argv += ["--out", str(out / "results.json"), "--no-progress", "--track"]
    argv += [
        "--foxglove",
        f"127.0.0.1:{port}",
        "--foxglove-min-score",
        str(MIN_SCORE),
        "--foxglove-wait",
        "30",
    ]
    assert main(argv) == EXIT_OK
    client.thread.join(timeout=30)
    assert not client.thread.is_alive(), "the server did not close the connection at the end of the run"
    return {
        "client": client,
        "results": json.loads((out / "results.json").read_text())["results"],
        "tracks": json.loads((out / "results.tracks.json").read_text())["results"],
        "report": json.loads((out / "results.latency.json").read_text()),
    }


def _entities(update) -> dict[str, object]:
    return {e.id: e for e in update.entities}


def test_scene_update_cubes_equal_the_results_boxes_above_the_threshold(live):
    updates, results = live["client"].messages[DETECTIONS_TOPIC], live["results"]
    assert len(updates) == len(results)  # one per frame, in frame order
    shown_total = 0
    for update, rows in zip(updates, results.values()):
        assert [d.type for d in update.deletions] == [1]  # every entity of the previous frame goes
        entities = _entities(update)
        shown = {f"det-{i}": b for i, b in enumerate(rows) if b["detection_score"] >= MIN_SCORE}
        assert set(entities) == set(shown)
        for ident, b in shown.items():
            cube = entities[ident].cubes[0]
            p, q = cube.pose.position, cube.pose.orientation
            assert [p.x, p.y, p.z] == pytest.approx(b["translation"], abs=1e-5)
            assert [q.w, q.x, q.y, q.z] == pytest.approx(b["rotation"], abs=1e-6)
            assert [cube.size.y, cube.size.x, cube.size.z] == pytest.approx(b["size"], abs=1e-5)  # w l h
            assert entities[ident].texts[0].text == f"{b['detection_name']} {b['detection_score']:.2f}"
        shown_total += len(shown)
    all_boxes = sum(len(r) for r in results.values())
    assert 0 < shown_total < all_boxes  # the threshold made a difference


def test_velocity_arrows_are_as_long_as_the_box_speed(live):
    update, rows = live["client"].messages[DETECTIONS_TOPIC][0], next(iter(live["results"].values()))
    for ident, entity in _entities(update).items():
        b = rows[int(ident.split("-")[1])]
        assert entity.arrows[0].shaft_length == pytest.approx(np.hypot(*b["velocity"]), abs=1e-5)


def test_every_camera_of_the_model_has_an_image_channel_whose_images_decode(live, dummy_export):
    from sparc.runtime.engine.manifest import Manifest

    client = live["client"]
    names = [ch["topic"] for ch in client.channels.values() if ch["topic"].endswith("/image")]
    assert sorted(names) == sorted(image_topic(c) for c in Manifest.load(dummy_export).config.camera_names)
    for topic in names:
        images = client.messages[topic]
        assert len(images) >= len(live["results"]) - 1  # the faults scene lacks one CAM_FRONT file
        for msg in images:
            img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
            assert msg.format == "jpeg" and img is not None and img.shape[2] == 3
            assert msg.frame_id == topic.split("/")[3]


def test_each_camera_publishes_its_calibration_with_the_recorded_intrinsics(live, small_recording):
    client = live["client"]
    sensors = json.loads((small_recording / "v1.0-mini" / "calibrated_sensor.json").read_text())
    recorded = {
        tuple(np.round(np.asarray(c["camera_intrinsic"]).ravel(), 6))
        for c in sensors
        if c["camera_intrinsic"]
    }
    for topic in [ch["topic"] for ch in client.channels.values() if ch["topic"].endswith("/image")]:
        channel, calibrations = topic.split("/")[3], client.messages[calibration_topic(topic.split("/")[3])]
        # one per image of the recorded size (the faults scene has one CAM_BACK image of another size)
        sizes = [
            cv2.imdecode(np.frombuffer(i.data, np.uint8), cv2.IMREAD_COLOR).shape[:2]
            for i in client.messages[topic]
        ]
        assert len(calibrations) == sum(hw == (IMAGE_H, IMAGE_W) for hw in sizes) > 0
        for cal in calibrations:
            assert (cal.frame_id, cal.width, cal.height) == (channel, IMAGE_W, IMAGE_H)
            assert tuple(np.round(np.asarray(cal.K), 6)) in recorded
            np.testing.assert_array_equal(
                np.asarray(cal.P).reshape(3, 4)[:, :3], np.asarray(cal.K).reshape(3, 3)
            )


def test_image_annotations_project_the_shown_boxes(live):
    client = live["client"]
    per_frame = defaultdict(int)
    for topic in [ch["topic"] for ch in client.channels.values() if ch["topic"].endswith("/annotations")]:
        assert client.metadata(topic)["score_threshold"] == f"{MIN_SCORE:g}"
        for k, msg in enumerate(client.messages[topic]):
            for pts in msg.points:
                assert pts.type == 4 and len(pts.points) % 2 == 0 and len(pts.points) > 0  # LINE_LIST
            per_frame[k] += len(msg.points)
    assert sum(per_frame.values()) > 0


def test_radar_point_cloud_carries_the_compensated_radial_velocity(live):
    clouds = live["client"].messages[RADAR_TOPIC]
    assert len(clouds) == len(live["results"])
    for cloud in clouds:
        assert [f.name for f in cloud.fields] == list(RADAR_FIELDS)
        pts = np.frombuffer(cloud.data, np.float32).reshape(-1, len(RADAR_FIELDS))  # (n, 5)
        assert cloud.point_stride == 4 * len(RADAR_FIELDS) and len(pts) > 0
        assert np.isfinite(pts).all() and cloud.frame_id == "map"
    assert live["client"].metadata(RADAR_TOPIC)["color_field"] == "radial_velocity"


def test_transforms_place_the_rig_in_the_map_every_frame(live):
    tfs = live["client"].messages[TF_TOPIC]
    assert len(tfs) == len(live["results"])
    for msg in tfs:
        pairs = {(t.parent_frame_id, t.child_frame_id) for t in msg.transforms}
        assert ("map", "base_link") in pairs and ("base_link", "CAM_FRONT") in pairs


def test_status_channel_reports_each_frame_with_its_stage_times(live):
    status = live["client"].messages[STATUS_TOPIC]
    frames = live["report"]["frames"]
    assert [s["frame"] for s in status] == [f["index"] for f in frames]
    assert [s["status"] for s in status] == [f["status"] for f in frames]
    for s in status:
        assert s["stages_ms"]["fusion_decoder"] > 0 and "live" not in s["stages_ms"]
        assert s["score_threshold"] == MIN_SCORE


def test_tracks_are_labelled_with_the_tracking_submission_ids(live):
    updates, tracks = live["client"].messages[TRACKS_TOPIC], live["tracks"]
    assert len(updates) == len(tracks)
    for update, rows in zip(updates, tracks.values()):
        assert sorted(_entities(update)) == sorted(f"track-{t['tracking_id']}" for t in rows)


def test_the_threshold_is_in_the_server_name_and_the_box_channels_metadata(live):
    client = live["client"]
    assert f">= {MIN_SCORE:g}" in client.server_info["name"]
    assert client.metadata(DETECTIONS_TOPIC)["score_threshold"] == f"{MIN_SCORE:g}"


def test_the_layout_file_shows_only_topics_the_live_view_publishes():
    layout = json.loads(LAYOUT_PATH.read_text())
    text = json.dumps(layout["configById"])
    published = {DETECTIONS_TOPIC, TRACKS_TOPIC, RADAR_TOPIC, TF_TOPIC, STATUS_TOPIC}
    published |= {image_topic(c) for c in ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT")}
    published |= {annotations_topic(c) for c in ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT")}
    published |= {calibration_topic(c) for c in ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT")}
    named = {t.split(".")[0] for t in _topics_in(text)}
    assert named and named <= published


def _topics_in(text: str) -> set[str]:
    import re

    return set(re.findall(r"/sparc/[A-Za-z0-9_/]+(?:\.[a-z_.]+)?|/tf\b", text))


def test_a_client_that_stops_reading_does_not_stall_the_run(dummy_export, small_recording):
    from sparc.runtime import Detector, open_recording

    with Detector.from_export(dummy_export, schedule="sequential") as det:
        frames = list(open_recording(small_recording, "v1.0-mini", config=det))[:3]
        config = FoxgloveConfig(port=0, backlog=2, linger_s=0)
        with FoxgloveSink(config, det.config.camera_names) as sink:
            url = f"ws://127.0.0.1:{sink.port}"
            # close_timeout: the client closes a socket it left unread; not the run's time to wait
            stalled = websockets_sync.connect(url, subprotocols=[SUBPROTOCOL], max_size=None, close_timeout=1)
            with stalled as ws:
                ws.recv(timeout=10)  # serverInfo
                advertise = json.loads(ws.recv(timeout=10))
                subs = [{"id": i + 1, "channelId": ch["id"]} for i, ch in enumerate(advertise["channels"])]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                done = threading.Event()
                runner = threading.Thread(target=lambda: (list(det.run(frames, sinks=[sink])), done.set()))
                runner.start()  # the client never reads again
                runner.join(timeout=120)
        assert done.is_set() and sink.frames_published == len(frames)


def test_without_foxglove_sdk_the_live_view_says_what_to_install(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "foxglove", None)  # as if not installed: import raises ImportError
    with pytest.raises(FoxgloveError, match=r"pip install 'sparc-deploy\[live\]'"):
        FoxgloveSink(FoxgloveConfig(port=0)).open()


def test_address_parsing_defaults_the_host_to_this_machine():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    with pytest.raises(FoxgloveError, match=r"\[HOST:\]PORT"):
        parse_address("localhost:http")
