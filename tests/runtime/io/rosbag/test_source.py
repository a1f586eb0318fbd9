"""ROS 2 bags as recordings: sparc-convert's bag reads back as the same frames as its folder."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from hypothesis import strategies as st  # noqa: E402

from sparc.config import SpaRCConfig  # noqa: E402
from sparc.runtime.apps.convert import convert  # noqa: E402
from sparc.runtime.errors import RecordingError  # noqa: E402
from sparc.runtime.io.load import load_frame  # noqa: E402
from sparc.runtime.io.recording import open_recording  # noqa: E402
from sparc.runtime.io.rosbag import MissingFieldError, TopicMappingError  # noqa: E402
from sparc.runtime.preprocess.radar import RadarPreprocessor  # noqa: E402


@pytest.fixture(scope="module")
def rec_and_bag(tmp_path_factory):
    from sparc.synth import make_recording

    root = tmp_path_factory.mktemp("bagrec")
    make_recording(root / "rec", scenes=2, frames=2, seed=1)
    counts = convert(root / "rec", "v1.0-mini", root / "bag")
    assert counts["scenes"] == 2 and counts["samples"] == 4
    return root / "rec", root / "bag"


def test_bag_frames_equal_folder_frames(rec_and_bag):
    rec, bag = rec_and_bag
    cfg = SpaRCConfig()
    folder = list(open_recording(rec, config=cfg))
    frames = list(open_recording(bag, config=cfg, format="rosbag2"))
    assert [(f.scene_name, f.sample_token, f.scene_start) for f in frames] == [
        (f.scene_name, f.sample_token, f.scene_start) for f in folder
    ]
    radar = RadarPreprocessor.from_config(cfg)
    for a, b in zip(folder, frames):
        assert b.error is None and b.issues == []
        assert np.array_equal(a.ego2global, b.ego2global) and a.timestamp_us == b.timestamp_us
        for ca, cb in zip(a.cameras, b.cameras):
            with open(ca.path, "rb") as f:
                assert f.read() == cb.data  # JPEG bytes unchanged
            assert ca.timestamp_us == cb.timestamp_us and ca.image_size == cb.image_size
            for m in ("intrinsic", "sensor2ego", "ego2global"):
                assert np.array_equal(getattr(ca, m), getattr(cb, m)), (ca.channel, m)
        assert [(r.channel, r.timestamp_us, r.is_key_frame) for r in a.radars] == [
            (r.channel, r.timestamp_us, r.is_key_frame) for r in b.radars
        ]
        for ra, rb in zip(a.radars, b.radars):
            assert np.array_equal(ra.sensor2ego, rb.sensor2ego) and np.array_equal(
                ra.ego2global, rb.ego2global
            )
        pa, pb = radar(load_frame(a)), radar(load_frame(b))
        for key, value in pa.arrays.items():
            assert np.array_equal(value, pb.arrays[key]), key


def test_sqlite3_bag_reads_the_same(rec_and_bag, tmp_path):
    rec, bag = rec_and_bag
    convert(rec, "v1.0-mini", tmp_path / "db", storage="sqlite3")
    assert list((tmp_path / "db").glob("*.db3"))
    cfg = SpaRCConfig()
    a = list(open_recording(bag, config=cfg, format="rosbag2"))
    b = list(open_recording(tmp_path / "db", config=cfg, format="rosbag2"))
    assert [f.sample_token for f in a] == [f.sample_token for f in b]
    for fa, fb in zip(a, b):
        assert [c.data for c in fa.cameras] == [c.data for c in fb.cameras]
        assert all(np.array_equal(x.data, y.data) for x, y in zip(fa.radars, fb.radars))


def test_bag_scene_selection(rec_and_bag):
    _, bag = rec_and_bag
    src = open_recording(bag, config=SpaRCConfig(), format="rosbag2")
    name = src.scene_names[1]
    one = open_recording(bag, config=SpaRCConfig(), format="rosbag2", scenes=[name])
    assert one.scene_names == [name] and len(one) == 2
    with pytest.raises(RecordingError, match="unknown scene"):
        open_recording(bag, config=SpaRCConfig(), format="rosbag2", scenes=["nope"])


def _yaml(tmp_path, text: str):
    p = tmp_path / "topics.yaml"
    p.write_text(text)
    return p


def test_yaml_mapping_generic_rig(rec_and_bag, tmp_path):
    """A mapping without the frame topic: every image of the first camera triggers a frame."""
    _, bag = rec_and_bag
    cams = "".join(
        f"  {c}: {{image: /{c}/image_rect_compressed, info: /{c}/camera_info}}\n"
        for c in SpaRCConfig().camera_names
    )
    topics = _yaml(
        tmp_path,
        f"frame_topic: /none\ncameras:\n{cams}radars:\n  RADAR_FRONT: {{points: /RADAR_FRONT/points}}\n",
    )
    frames = list(open_recording(bag, config=SpaRCConfig(), format="rosbag2", topics=topics))
    stamps = [f.timestamp_us for f in frames]  # every CAM_FRONT image (keyframes and sweeps) is a frame
    assert len(frames) > 4 and stamps == sorted(stamps) and all(f.error is None for f in frames)
    assert all(c is not None for f in frames for c in f.cameras)
    assert {r.channel for f in frames for r in f.radars} == {"RADAR_FRONT"}


def test_yaml_unknown_topic(rec_and_bag, tmp_path):
    _, bag = rec_and_bag
    topics = _yaml(tmp_path, "cameras:\n  CAM_FRONT: {image: /cam_front/compressed, info: /cam_front/info}\n")
    with pytest.raises(RecordingError, match="/cam_front/compressed") as e:
        open_recording(bag, config=SpaRCConfig(), format="rosbag2", topics=topics)
    assert isinstance(e.value.__cause__, TopicMappingError)
    with pytest.raises(RecordingError, match="unknown key"):
        open_recording(bag, config=SpaRCConfig(), format="rosbag2", topics=_yaml(tmp_path, "camras: {}\n"))


def test_cloud_missing_field(rec_and_bag, tmp_path):
    """A radar whose clouds lack the field the mapping names: a typed error naming topic and time."""
    _, bag = rec_and_bag
    cams = "".join(
        f"  {c}: {{image: /{c}/image_rect_compressed, info: /{c}/camera_info}}\n"
        for c in SpaRCConfig().camera_names
    )
    topics = _yaml(
        tmp_path,
        f"cameras:\n{cams}radars:\n  RADAR_FRONT: {{points: /RADAR_FRONT/points, fields: {{rcs: rcs_dbsm}}}}\n",
    )
    with pytest.raises(RecordingError, match=r"/RADAR_FRONT/points at \d+\.\d+ s lacks field") as e:
        open_recording(bag, config=SpaRCConfig(), format="rosbag2", topics=topics)
    assert isinstance(e.value.__cause__, MissingFieldError)


def test_late_camera_degrades_the_frame(rec_and_bag, tmp_path, monkeypatch):
    """A camera with no image near the frame time: the frame comes out degraded with the reason
    (camera zero-filled), never skipped."""
    import sparc.runtime.io.rosbag.source as rb
    from sparc.runtime.io.rosbag.mapping import TopicMapping

    _, bag = rec_and_bag
    monkeypatch.setattr(rb, "CAMERA_TOLERANCE_US", 0)  # only the trigger camera's own image is near enough
    src = rb.RosbagSource(bag, TopicMapping.from_dict({**_mapping_dict(), "frame_topic": None}))
    frames = list(src)
    assert len(frames) == len(src) > 4
    for f in frames:
        assert f.cameras[0] is not None and all(c is None for c in f.cameras[1:])
        missing = [i for i in f.issues if i.kind == "missing_record" and i.action == "camera zero-filled"]
        assert len(missing) == len(f.cameras) - 1 and "/image_rect_compressed" in missing[0].message


def _mapping_dict() -> dict:
    cams = {
        c: {"image": f"/{c}/image_rect_compressed", "info": f"/{c}/camera_info"}
        for c in SpaRCConfig().camera_names
    }
    return {"cameras": cams, "radars": {"RADAR_FRONT": {"points": "/RADAR_FRONT/points"}}}


def test_convert_missing_file(tmp_path):
    from sparc.runtime.apps.convert import ConvertError
    from sparc.synth import make_recording

    make_recording(tmp_path / "rec", scenes=1, frames=1, seed=2)
    jpg = next((tmp_path / "rec" / "samples" / "CAM_BACK").glob("*.jpg"))
    jpg.unlink()
    with pytest.raises(ConvertError, match="CAM_BACK image"):
        convert(tmp_path / "rec", "v1.0-mini", tmp_path / "bag")


# ------------------------------------------------------------------ bad input (issues 12 and 14)


def _rewrite(src, dst, edit=None, storage: str = "mcap"):
    """Copies bag `src` to `dst` through edit(topic, log_ns, msg) -> [(topic, log_ns, msg), ...]."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    from sparc.runtime.io.rosbag.msgs import typestore

    store = typestore()
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    with Reader(src) as r, Writer(dst, version=9, storage_plugin=plugin) as w:
        conns, types = {}, {c.topic: c.msgtype for c in r.connections}
        for conn, log_ns, raw in r.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            for topic, t, m in [(conn.topic, log_ns, msg)] if edit is None else edit(conn.topic, log_ns, msg):
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, types[topic], typestore=store)
                w.write(conns[topic], t, store.serialize_cdr(m, types[topic]))
    return dst


def _stamp(msg) -> int:
    from sparc.runtime.io.rosbag.msgs import stamp_us

    return stamp_us(msg.header.stamp)


@pytest.fixture(scope="module")
def trigger_times(rec_and_bag, tmp_path_factory):
    """The frame times of the module's bag, in order."""
    import json

    times = []

    def grab(topic, log_ns, msg):
        if topic == "/sparc/sample":
            times.append(json.loads(msg.data)["timestamp"])
        return [(topic, log_ns, msg)]

    _rewrite(rec_and_bag[1], tmp_path_factory.mktemp("times") / "bag", grab)
    return times


def test_out_of_order_image_is_reported_not_used(rec_and_bag, trigger_times, tmp_path):
    """An image whose stamp is earlier than the one before it: not used, and the frame logged near it
    says so (topic, log time, both stamps); every frame still comes out, that camera from the nearest
    in-order image."""
    from sparc.runtime.io.rosbag.msgs import stamp
    from sparc.runtime.io.rosbag.source import RosbagSource

    t1 = trigger_times[1]

    def early(topic, log_ns, msg):
        if topic == "/CAM_BACK/image_rect_compressed" and abs(_stamp(msg) - t1) < 40_000:
            msg.header.stamp = stamp(trigger_times[0] - 300_000)
        return [(topic, log_ns, msg)]

    frames = list(RosbagSource(_rewrite(rec_and_bag[1], tmp_path / "bag", early)))
    assert len(frames) == len(trigger_times) and all(f.error is None for f in frames)
    (hit,) = [f for f in frames if f.timestamp_us == t1]
    (issue,) = [i for i in hit.issues if i.sensor == "CAM_BACK"]
    assert issue.kind == "timestamp_order" and "not used" in issue.message
    assert "/CAM_BACK/image_rect_compressed logged at" in issue.message and "not after" in issue.message
    assert issue.action == "message not used; the nearest in-order image used"  # a sweep image 83 ms off


def test_out_of_order_frame_resets_memory(rec_and_bag, trigger_times, tmp_path):
    """A frame trigger earlier than the previous one: kept in its place (as logged), treated as a scene
    start, with the reason (as the nuScenes path does)."""
    import json

    from sparc.runtime.io.rosbag.source import RosbagSource

    def back(topic, log_ns, msg):
        if topic == "/sparc/sample":
            doc = json.loads(msg.data)
            if doc["timestamp"] == trigger_times[1]:
                msg.data = json.dumps({**doc, "timestamp": trigger_times[0] - 1000})
        return [(topic, log_ns, msg)]

    frames = list(RosbagSource(_rewrite(rec_and_bag[1], tmp_path / "bag", back)))
    assert [f.timestamp_us for f in frames[:2]] == [trigger_times[0], trigger_times[0] - 1000]
    second = frames[1]
    assert second.scene_start and second.index_in_scene == 1
    order = [i for i in second.issues if i.kind == "timestamp_order"]
    assert order and "is not after the previous frame's" in order[0].message
    assert order[0].action == "memory reset: frame treated as a scene start"


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_truncated_bag_is_a_typed_error_saying_cut_short(rec_and_bag, tmp_path, storage):
    from sparc.runtime.io.errors import CorruptFileError
    from sparc.runtime.io.rosbag.source import RosbagSource

    bag = _rewrite(rec_and_bag[1], tmp_path / "bag", storage=storage)
    (store,) = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    data = store.read_bytes()
    store.write_bytes(data[: len(data) // 2])  # cut mid-message
    with pytest.raises(CorruptFileError, match="cut short") as e:
        RosbagSource(bag)
    assert e.value.file == str(bag)


def test_camera_without_camera_info_raises_naming_topic_and_time(rec_and_bag, tmp_path):
    from sparc.runtime.io.errors import MissingRecordError
    from sparc.runtime.io.rosbag.source import RosbagSource

    bag = _rewrite(
        rec_and_bag[1], tmp_path / "bag", lambda t, n, m: [] if t == "/CAM_BACK/camera_info" else [(t, n, m)]
    )
    with pytest.raises(
        MissingRecordError,
        match=r"/CAM_BACK/image_rect_compressed \(first image at \d+\.\d+ s\) has no CameraInfo on /CAM_BACK/camera_info",
    ) as e:
        RosbagSource(bag)
    assert e.value.sensor == "CAM_BACK"


def test_camera_info_after_the_image_is_reported(rec_and_bag, trigger_times, tmp_path):
    """CameraInfo recorded only from a later time: the earlier frame uses it and says so."""
    from sparc.runtime.io.rosbag.source import RosbagSource

    def late(topic, log_ns, msg):
        drop = topic == "/CAM_BACK/camera_info" and _stamp(msg) < trigger_times[1] - 60_000
        return [] if drop else [(topic, log_ns, msg)]

    first = next(iter(RosbagSource(_rewrite(rec_and_bag[1], tmp_path / "bag", late))))
    (issue,) = first.issues
    assert issue.sensor == "CAM_BACK" and issue.action == "later CameraInfo used"
    assert "no CameraInfo on /CAM_BACK/camera_info at or before the image at" in issue.message


def test_camera_without_transform_raises_naming_topic_and_time(rec_and_bag, tmp_path):
    from sparc.runtime.io.rosbag.errors import MissingTransformError
    from sparc.runtime.io.rosbag.source import RosbagSource

    def no_tf(topic, log_ns, msg):
        if topic == "/tf_static":
            msg.transforms = [x for x in msg.transforms if x.child_frame_id != "CAM_BACK"]
        return [(topic, log_ns, msg)]

    with pytest.raises(
        MissingTransformError,
        match=r"/CAM_BACK/image_rect_compressed .* at \d+\.\d+ s: no transform base_link -> CAM_BACK",
    ):
        RosbagSource(_rewrite(rec_and_bag[1], tmp_path / "bag", no_tf))


def test_one_cloud_lacking_a_field_degrades_its_frame(rec_and_bag, trigger_times, tmp_path):
    """Later clouds without vx_comp: the run opens (the first cloud has it), those sweeps are skipped
    with the reason; a first cloud lacking it while later ones have it opens too."""
    from sparc.runtime.io.rosbag.source import RosbagSource

    def lacks(when):
        def edit(topic, log_ns, msg):
            if topic == "/RADAR_FRONT/points" and when(_stamp(msg)):
                msg.fields = [f for f in msg.fields if f.name != "vx_comp"]
            return [(topic, log_ns, msg)]

        return edit

    t1 = trigger_times[1]
    frames = list(
        RosbagSource(_rewrite(rec_and_bag[1], tmp_path / "a", lacks(lambda us: abs(us - t1) < 40_000)))
    )
    (hit,) = [f for f in frames if f.timestamp_us == t1]
    missing = [i for i in hit.issues if i.kind == "missing_field"]
    assert missing and missing[0].sensor == "RADAR_FRONT" and missing[0].action == "sweep skipped"
    assert "/RADAR_FRONT/points at" in missing[0].message and "['vx_comp']" in missing[0].message
    first = min(trigger_times) - 400_000
    src = RosbagSource(_rewrite(rec_and_bag[1], tmp_path / "b", lacks(lambda us: us < first)))
    assert len(list(src)) == len(trigger_times)


@pytest.mark.parametrize("how", ["dotdot", "absolute", "symlink"])
def test_storage_names_outside_the_bag_are_refused(rec_and_bag, tmp_path, monkeypatch, how):
    """metadata.yaml naming a storage file outside the bag folder: refused before rosbags opens anything."""
    import shutil

    import rosbags.rosbag2

    from sparc.runtime.io.errors import PathOutsideRootError
    from sparc.runtime.io.rosbag.source import RosbagSource

    bag = tmp_path / "bag"
    shutil.copytree(rec_and_bag[1], bag)
    outside = tmp_path / "outside.mcap"
    shutil.move(bag / "bag.mcap", outside)
    meta = bag / "metadata.yaml"
    if how == "symlink":
        (bag / "bag.mcap").symlink_to(outside)
    else:
        name = "../outside.mcap" if how == "dotdot" else str(outside)
        meta.write_text(meta.read_text().replace("- bag.mcap", f"- {name}"))

    def never(*a, **k):
        raise AssertionError("rosbags was asked to open the bag")

    monkeypatch.setattr(rosbags.rosbag2, "Reader", never)
    with pytest.raises(PathOutsideRootError, match="metadata.yaml|outside|absolute|'..'") as e:
        RosbagSource(bag)
    assert "relative_file_paths" in str(e.value)


# ------------------------------------------------------------------ fuzzing

FUZZ_TOPICS = ("/CAM_FRONT/image_rect_compressed", "/CAM_FRONT/camera_info", "/RADAR_FRONT/points")


@pytest.fixture(scope="module")
def tiny_bag(rec_and_bag, tmp_path_factory):
    """One camera, one radar, the transforms and frame triggers of the module's bag; JPEGs cut to 64
    bytes (the source hands them over undecoded), so mutations land on the bag's structure."""

    def small(topic, log_ns, msg):
        if topic not in (*FUZZ_TOPICS, "/tf", "/tf_static", "/sparc/sample"):
            return []
        if topic == FUZZ_TOPICS[0]:
            msg.data = msg.data[:64]
        if topic == "/tf_static":
            msg.transforms = [x for x in msg.transforms if x.child_frame_id in ("CAM_FRONT", "RADAR_FRONT")]
        return [(topic, log_ns, msg)]

    return _rewrite(rec_and_bag[1], tmp_path_factory.mktemp("tiny") / "bag", small)


def _fuzz_mapping():
    from sparc.runtime.io.rosbag.mapping import TopicMapping

    return TopicMapping.from_dict(
        {
            "cameras": {"CAM_FRONT": {"image": FUZZ_TOPICS[0], "info": FUZZ_TOPICS[1]}},
            "radars": {"RADAR_FRONT": {"points": FUZZ_TOPICS[2]}},
        }
    )


@st.composite
def _mutations(draw, size: int):
    ops = []
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "flip", "set", "cut"]))
        ops.append((op, draw(st.integers(0, size - 1)), draw(st.integers(0, 255))))
    return ops


def _apply(data: bytes, ops) -> bytes:
    buf = bytearray(data)
    for op, pos, value in ops:
        pos = min(pos, len(buf) - 1)
        if pos < 0:
            break
        if op == "flip":
            buf[pos] ^= 1 << (value % 8)
        elif op == "set":
            buf[pos] = value
        else:
            del buf[pos:]
    return bytes(buf)


def test_mutated_bag_gives_frames_or_typed_errors(tiny_bag, tmp_path_factory):
    """Byte flips and truncations of a small valid bag (its MCAP file or its metadata.yaml): opening and
    reading it gives frames (degraded with reasons where they are) or raises the runtime's typed error
    (SparcRuntimeError); every frame of an opened bag comes out; each case bounded in time."""
    import shutil

    from hypothesis import HealthCheck, given, settings

    from sparc.runtime.errors import SparcRuntimeError
    from sparc.runtime.io.rosbag.source import RosbagSource

    work = tmp_path_factory.mktemp("fuzz") / "bag"
    shutil.copytree(tiny_bag, work)
    seeds = {name: (tiny_bag / name).read_bytes() for name in ("bag.mcap", "metadata.yaml")}
    mapping = _fuzz_mapping()

    @settings(
        max_examples=120,
        deadline=2000,  # ms per case: a hang fails the test
        suppress_health_check=[HealthCheck.too_slow],
        derandomize=True,
        database=None,
    )
    @given(name=st.sampled_from(["bag.mcap", "bag.mcap", "bag.mcap", "metadata.yaml"]), data=st.data())
    def case(name, data):
        for other, seed in seeds.items():
            (work / other).write_bytes(seed)
        ops = data.draw(_mutations(len(seeds[name])))
        (work / name).write_bytes(_apply(seeds[name], ops))
        try:
            src = RosbagSource(work, mapping, cameras=["CAM_FRONT"])
        except SparcRuntimeError:
            return
        frames = list(src)
        src.close()
        assert len(frames) == len(src)
        for f in frames:
            assert f.error is None or isinstance(f.error, SparcRuntimeError)
            assert all(i.message and i.action for i in f.issues)

    case()


def test_transforms_and_camera_info_out_of_stamp_order_are_noted(rec_and_bag, tmp_path):
    """A /tf message and a CameraInfo stamped before the message logged before them on their topic are
    used in stamp order, and the source's notes say how many, on which topic and transform."""
    from sparc.runtime.io.rosbag.msgs import stamp
    from sparc.runtime.io.rosbag.source import RosbagSource

    last: dict[str, int] = {}

    def swap_back(topic, log_ns, msg):
        if topic in ("/tf", "/CAM_FRONT/camera_info"):
            stamped = msg.transforms if topic == "/tf" else [msg]
            if topic in last and last[topic] > 0:  # the second message on the topic: 1 ms before the first
                for m in stamped:
                    m.header.stamp = stamp(last[topic] - 1000)
                last[topic] = -1
            elif topic not in last:
                last[topic] = _stamp(stamped[0])
        return [(topic, log_ns, msg)]

    src = RosbagSource(_rewrite(rec_and_bag[1], tmp_path / "bag", swap_back))
    frames = list(src)
    assert frames and all(f.error is None for f in frames)
    notes = src.notes
    assert any("/tf transform(s)" in n and "out of stamp order; used in stamp order" in n for n in notes), (
        notes
    )
    assert any("1 CameraInfo message(s) on /CAM_FRONT/camera_info" in n for n in notes), notes


def test_an_in_order_bag_has_no_notes(rec_and_bag):
    from sparc.runtime.io.rosbag.source import RosbagSource

    assert RosbagSource(rec_and_bag[1]).notes == []


# ------------------------------------------------------------------ bags as robot stacks record them

RENAMED = {  # model field -> the robot's cloud field
    "rcs": "rcs_dbsm",
    "vx_comp": "vel_x_comp",
    "vy_comp": "vel_y_comp",
    "dyn_prop": "dynamic_property",
}
KIT = ([1.0, 0.0, 0.0, 0.0], [0.9, 0.0, 1.6])  # base_link -> sensor_kit_base_link
OPTICAL = ([0.5, -0.5, 0.5, -0.5], [0.0, 0.0, 0.0])  # camera_link (x forward) -> optical (z forward)
MAP_ODOM = ([np.cos(0.3), 0.0, 0.0, np.sin(0.3)], [100.0, -50.0, 0.0])  # map -> odom
POINTFIELD = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}
CUT_RADARS = ("RADAR_FRONT", "RADAR_BACK_LEFT")  # radars whose sweeps end before the last sample
ROW_PAD = 8  # bytes after each row of the rgb8 images


def _robot_topics(cams, radars) -> str:
    """The topic YAML a user writes for the robot rig of `_robot_bag`."""
    lines = ["frame_topic: /sparc/sample", "map_frame: map", "base_frame: base_link", "cameras:"]
    for i, ch in enumerate(cams):
        cam = f"/sensing/camera/camera{i}"
        lines.append(f"  {ch}: {{image: {cam}/image_raw, info: {cam}/camera_info}}")
    lines.append("radars:")
    for i, ch in enumerate(radars):
        lines += [f"  {ch}:", f"    points: /sensing/radar/radar{i}/points", "    fields:"]
        lines += [f"      {k}: {v}" for k, v in RENAMED.items()]
    return "\n".join(lines) + "\n"


def _robot_cloud_dtype() -> np.dtype:
    """The 18 nuScenes fields renamed (RENAMED), in reverse order, 2 bytes of padding after each, then
    an extra `snr` field and 3 bytes of padding."""
    from sparc.runtime.io.pcd import NUSCENES_RADAR_DTYPE, NUSCENES_RADAR_FIELDS

    names, formats, offsets, off = [], [], [], 0
    for f in [*reversed(NUSCENES_RADAR_FIELDS), "snr"]:
        dt = np.dtype("<f4") if f == "snr" else NUSCENES_RADAR_DTYPE.fields[f][0]
        names.append(RENAMED.get(f, f))
        formats.append(dt)
        offsets.append(off)
        off += dt.itemsize + 2
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": off + 1})


def _robot_cloud(path: str, us: int, frame_id: str):
    from sparc.runtime.io.pcd import NUSCENES_RADAR_FIELDS, read_nuscenes_radar_pcd
    from sparc.runtime.io.rosbag.msgs import header, msg

    pts = read_nuscenes_radar_pcd(path)  # (n, 18) float32 of the PCD's values
    dt = _robot_cloud_dtype()
    rec = np.zeros(len(pts), dtype=dt)
    for i, f in enumerate(NUSCENES_RADAR_FIELDS):
        rec[RENAMED.get(f, f)] = pts[:, i]
    rec["snr"] = 7.5
    fields = [
        msg(
            "sensor_msgs/msg/PointField",
            name=n,
            offset=dt.fields[n][1],
            datatype=POINTFIELD[dt.fields[n][0].str[1:]],
            count=1,
        )
        for n in dt.names
    ]
    return msg(
        "sensor_msgs/msg/PointCloud2",
        header=header(us, frame_id),
        height=1,
        width=len(rec),
        fields=fields,
        is_bigendian=False,
        point_step=dt.itemsize,
        row_step=dt.itemsize * len(rec),
        data=np.frombuffer(rec.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


def _robot_image(path: str, us: int, frame_id: str, rgb: bool):
    """The JPEG decoded to a raw Image: bgr8, or rgb8 with ROW_PAD bytes of padding per row."""
    import cv2

    from sparc.runtime.io.rosbag.msgs import empty, header

    img = cv2.imread(path, cv2.IMREAD_COLOR)  # (h, w, 3) BGR
    h, w = img.shape[:2]
    rows = (img[..., ::-1] if rgb else img).reshape(h, w * 3)  # (h, w * 3)
    pad = ROW_PAD if rgb else 0
    rows = np.concatenate([rows, np.zeros((h, pad), np.uint8)], axis=1)  # (h, w * 3 + pad)
    enc = "rgb8" if rgb else "bgr8"
    return empty(
        "sensor_msgs/msg/Image",
        header=header(us, frame_id),
        height=h,
        width=w,
        encoding=enc,
        step=w * 3 + pad,
        data=rows.reshape(-1),
    )


def _link(parent_of_child, child_to_base) -> tuple:
    """(wxyz, xyz) of the link whose product with `parent_of_child` (parent -> base) is `child_to_base`."""
    from sparc.calib.rotation import matrix_to_quat

    t = np.linalg.inv(parent_of_child) @ child_to_base
    return matrix_to_quat(t[:3, :3]), t[:3, 3]


def _robot_bag(rec, out, cams, radars):
    """A bag as a robot stack records the recording `rec`: a tf tree (map -> odom static, odom ->
    base_link dynamic; base_link -> sensor_kit_base_link -> cameraN/camera_link ->
    cameraN/camera_optical_link and -> radarN/radar_link), raw keyframe images (bgr8 and padded rgb8
    in turn), radar clouds with renamed, reordered and padded fields and an extra one, a frame trigger
    per sample; written with rosbags' writer from the tables."""
    import json

    from rosbags.rosbag2 import StoragePlugin, Writer

    from sparc.calib import make_transform
    from sparc.runtime.io.rosbag.msgs import empty, header, msg, transform_stamped, typestore

    tab = {
        n: json.loads((rec / "v1.0-mini" / f"{n}.json").read_text())
        for n in ("sample_data", "calibrated_sensor", "sensor", "ego_pose", "sample", "scene")
    }
    calib = {r["token"]: r for r in tab["calibrated_sensor"]}
    channel = {r["token"]: r["channel"] for r in tab["sensor"]}
    pose = {r["token"]: r for r in tab["ego_pose"]}
    kit, optical, map_odom = make_transform(*KIT), make_transform(*OPTICAL), make_transform(*MAP_ODOM)
    frame_of = {ch: f"camera{i}/camera_optical_link" for i, ch in enumerate(cams)}
    frame_of.update({ch: f"radar{i}/radar_link" for i, ch in enumerate(radars)})
    topic_of = {ch: f"/sensing/camera/camera{i}/image_raw" for i, ch in enumerate(cams)}
    topic_of.update({ch: f"/sensing/radar/radar{i}/points" for i, ch in enumerate(radars)})
    events, statics, keyframes, poses = [], {}, {}, set()  # events: (us, order, topic, type, message)
    for sd in tab["sample_data"]:
        cs = calib[sd["calibrated_sensor_token"]]
        ch, us, path = channel[cs["sensor_token"]], sd["timestamp"], str(rec / sd["filename"])
        if ch not in frame_of or (ch in cams and not sd["is_key_frame"]):
            continue
        statics[ch] = make_transform(cs["rotation"], cs["translation"])
        if sd["is_key_frame"]:
            keyframes.setdefault(sd["sample_token"], {})[ch] = us
        ep = pose[sd["ego_pose_token"]]
        if ep["token"] not in poses:
            poses.add(ep["token"])
            odom = _link(map_odom, make_transform(ep["rotation"], ep["translation"]))
            tf = transform_stamped(ep["timestamp"], "odom", "base_link", *odom)
            events.append(
                (
                    ep["timestamp"],
                    0,
                    "/tf",
                    "tf2_msgs/msg/TFMessage",
                    msg("tf2_msgs/msg/TFMessage", transforms=[tf]),
                )
            )
        if ch in cams:
            i = cams.index(ch)
            events.append(
                (
                    us,
                    2,
                    topic_of[ch],
                    "sensor_msgs/msg/Image",
                    _robot_image(path, us, frame_of[ch], i % 2 == 1),
                )
            )
            info = empty(
                "sensor_msgs/msg/CameraInfo",
                header=header(us, frame_of[ch]),
                height=sd["height"],
                width=sd["width"],
                k=np.asarray(cs["camera_intrinsic"], dtype=np.float64).reshape(9),
            )
            events.append(
                (us, 1, f"/sensing/camera/camera{i}/camera_info", "sensor_msgs/msg/CameraInfo", info)
            )
        else:
            events.append(
                (us, 3, topic_of[ch], "sensor_msgs/msg/PointCloud2", _robot_cloud(path, us, frame_of[ch]))
            )
    scene = {r["token"]: r["name"] for r in tab["scene"]}
    for s in tab["sample"]:
        doc = {
            "scene": scene[s["scene_token"]],
            "scene_token": s["scene_token"],
            "sample_token": s["token"],
            "timestamp": s["timestamp"],
            "keyframes": keyframes.get(s["token"], {}),
        }
        events.append(
            (
                s["timestamp"],
                4,
                "/sparc/sample",
                "std_msgs/msg/String",
                msg("std_msgs/msg/String", data=json.dumps(doc)),
            )
        )
    t0 = min(e[0] for e in events)
    links = [
        transform_stamped(t0, "map", "odom", *MAP_ODOM),
        transform_stamped(t0, "base_link", "sensor_kit_base_link", *KIT),
    ]
    for ch, s2e in statics.items():
        if ch in cams:
            link = frame_of[ch].replace("camera_optical_link", "camera_link")
            links.append(
                transform_stamped(t0, "sensor_kit_base_link", link, *_link(kit, s2e @ np.linalg.inv(optical)))
            )
            links.append(transform_stamped(t0, link, frame_of[ch], *OPTICAL))
        else:
            links.append(transform_stamped(t0, "sensor_kit_base_link", frame_of[ch], *_link(kit, s2e)))
    events.append(
        (t0, -1, "/tf_static", "tf2_msgs/msg/TFMessage", msg("tf2_msgs/msg/TFMessage", transforms=links))
    )
    store, conns = typestore(), {}
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for us, _, topic, msgtype, message in sorted(events, key=lambda e: (e[0], e[1], e[2])):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            w.write(conns[topic], int(us) * 1000, store.serialize_cdr(message, msgtype))
    return out


def _cut_radars(rec) -> None:
    """Deletes the last sample's keyframe sweep of CUT_RADARS from the tables: their sweeps end before
    the last sample (no keyframe record for them there)."""
    import json

    path = rec / "v1.0-mini" / "sample_data.json"
    sds = json.loads(path.read_text())
    last = max(json.loads((rec / "v1.0-mini" / "sample.json").read_text()), key=lambda s: s["timestamp"])
    cut = {
        sd["token"]
        for sd in sds
        if sd["is_key_frame"]
        and sd["sample_token"] == last["token"]
        and any(f"/{ch}/" in sd["filename"] for ch in CUT_RADARS)
    }
    kept = [sd for sd in sds if sd["token"] not in cut]
    for sd in kept:
        sd["next"] = "" if sd["next"] in cut else sd["next"]
    path.write_text(json.dumps(kept))


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    """(folder frames, robot-bag frames, topic YAML) of one tiny recording whose CUT_RADARS' sweeps end
    before its last sample."""
    from sparc.runtime.io.nuscenes import NUSCENES_RADARS
    from sparc.synth import make_recording

    root = tmp_path_factory.mktemp("robot")
    make_recording(root / "rec", scenes=1, frames=2, seed=3)
    _cut_radars(root / "rec")
    cfg = SpaRCConfig()
    cams, radars = list(cfg.camera_names), list(NUSCENES_RADARS)
    _robot_bag(root / "rec", root / "bag", cams, radars)
    topics = _yaml(root, _robot_topics(cams, radars))
    folder = list(open_recording(root / "rec", config=cfg))
    bag = list(open_recording(root / "bag", config=cfg, format="rosbag2", topics=topics))
    return folder, bag, root / "bag", topics


def _issues(frame) -> list[tuple]:
    return [(i.kind, i.sensor, i.action) for i in frame.issues]


def test_robot_bag_frames_equal_folder_frames(robot):
    """A tf tree, raw bgr8 / padded rgb8 images and renamed, reordered, padded clouds with an extra
    field read as the folder's frames (matrices to rounding: the tree is a product of links)."""
    import cv2

    folder, bag, _, _ = robot
    assert [(f.sample_token, f.timestamp_us, f.scene_start) for f in bag] == [
        (f.sample_token, f.timestamp_us, f.scene_start) for f in folder
    ]
    close = {"rtol": 0, "atol": 1e-6}  # metres at ~1 km from the map origin
    radar = RadarPreprocessor.from_config(SpaRCConfig())
    for a, b in zip(folder, bag):
        assert b.error is None and _issues(a) == _issues(b)
        np.testing.assert_allclose(a.ego2global, b.ego2global, **close)
        for ca, cb in zip(a.cameras, b.cameras):
            assert np.array_equal(cv2.imread(ca.path, cv2.IMREAD_COLOR), cb.data), ca.channel
            assert ca.timestamp_us == cb.timestamp_us and ca.image_size == cb.image_size
            assert np.array_equal(ca.intrinsic, cb.intrinsic)
            np.testing.assert_allclose(ca.sensor2ego, cb.sensor2ego, **close)
            np.testing.assert_allclose(ca.ego2global, cb.ego2global, **close)
        assert [(r.channel, r.timestamp_us, r.is_key_frame) for r in a.radars] == [
            (r.channel, r.timestamp_us, r.is_key_frame) for r in b.radars
        ]
        for ra, rb in zip(load_frame(a).radars, b.radars):
            pts = np.stack([rb.data[f].astype(np.float32) for f in rb.data.dtype.names], axis=1)  # (n, 18)
            assert np.array_equal(ra.data, pts), ra.channel
        pa, pb = radar(load_frame(a)), radar(b)
        for key, value in pa.arrays.items():
            np.testing.assert_allclose(value, pb.arrays[key], rtol=0, atol=1e-5, err_msg=key)


def test_missing_keyframe_is_the_nearest_earlier_sweep_in_folder_and_bag(robot):
    """Radars without a keyframe record in the last sample: both sources use each one's latest sweep
    within MISSING_KEYFRAME_WINDOW_US before the sample and report it (RADAR_FRONT's is 73 ms before),
    or skip the radar when there is none (RADAR_BACK_LEFT's is older)."""
    from sparc.runtime.io.nuscenes import KEYFRAME_FALLBACK_ACTION, MISSING_KEYFRAME_WINDOW_US

    folder, bag, _, _ = robot
    for first, last in (folder, bag):
        assert first.issues == []
        assert [(i.sensor, i.action) for i in last.issues] == [
            ("RADAR_FRONT", KEYFRAME_FALLBACK_ACTION),
            ("RADAR_BACK_LEFT", "radar skipped"),
        ]
        front = [r for r in last.radars if r.channel == "RADAR_FRONT"]
        assert not front[0].is_key_frame
        assert last.timestamp_us - MISSING_KEYFRAME_WINDOW_US <= front[0].timestamp_us < last.timestamp_us
        assert "RADAR_BACK_LEFT" not in {r.channel for r in last.radars}
    assert [r.timestamp_us for r in folder[1].radars] == [r.timestamp_us for r in bag[1].radars]


def test_robot_bag_with_a_broken_tf_tree_names_the_missing_link(robot, tmp_path):
    _, _, bag, topics = robot

    def no_link(topic, log_ns, msg):
        if topic == "/tf_static":
            msg.transforms = [x for x in msg.transforms if x.child_frame_id != "camera0/camera_link"]
        return [(topic, log_ns, msg)]

    broken = _rewrite(bag, tmp_path / "bag", no_link)
    with pytest.raises(
        RecordingError, match=r"/sensing/camera/camera0/image_raw \(frame_id 'camera0/camera_optical_link'\)"
    ) as e:
        open_recording(broken, config=SpaRCConfig(), format="rosbag2", topics=topics)
    assert "stops at 'camera0/camera_link', which has no parent" in str(e.value)


def test_robot_bag_without_a_frame_topic_is_triggered_by_the_first_camera(robot, tmp_path):
    """The user's YAML with frame_topic: null: each CAM_FRONT image is a frame, read at its stamp."""
    folder, _, bag, topics = robot
    text = topics.read_text().replace("frame_topic: /sparc/sample", "frame_topic: null")
    frames = list(open_recording(bag, config=SpaRCConfig(), format="rosbag2", topics=_yaml(tmp_path, text)))
    assert [f.timestamp_us for f in frames] == [f.cameras[0].timestamp_us for f in folder]
    assert all(f.error is None and all(c is not None for c in f.cameras) for f in frames)


def test_converted_bag_applies_the_folders_keyframe_policy(robot, tmp_path):
    """sparc-convert writes the keyframes the tables have; its bag falls back like the folder does."""
    folder, _, bag, _ = robot
    convert(bag.parent / "rec", "v1.0-mini", tmp_path / "bag")
    frames = list(open_recording(tmp_path / "bag", config=SpaRCConfig(), format="rosbag2"))
    assert [_issues(f) for f in frames] == [_issues(f) for f in folder]
    assert [[r.timestamp_us for r in f.radars] for f in frames] == [
        [r.timestamp_us for r in f.radars] for f in folder
    ]


# ------------------------------------------------------------------ Foxglove protobuf MCAP

FOXGLOVE_NUMERIC = {1: 2, 2: 1, 3: 4, 4: 3, 5: 6, 6: 5, 7: 7, 8: 8}  # PointField datatype -> NumericType


def _foxglove_mcap(bag, out):
    """The robot bag's messages as a Foxglove protobuf MCAP file (RawImage, CameraCalibration,
    PointCloud, FrameTransforms), written with mcap-protobuf-support's writer; no frame topic."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap_protobuf.writer import Writer as ProtobufWriter
    from rosbags.rosbag2 import Reader

    from sparc.runtime.io.rosbag.msgs import typestore

    def ts(stamp):
        return Timestamp(seconds=stamp.sec, nanos=stamp.nanosec)

    def tf(t):
        r, x = t.transform.rotation, t.transform.translation
        return FrameTransform(
            timestamp=ts(t.header.stamp),
            parent_frame_id=t.header.frame_id,
            child_frame_id=t.child_frame_id,
            translation={"x": x.x, "y": x.y, "z": x.z},
            rotation={"x": r.x, "y": r.y, "z": r.z, "w": r.w},
        )

    def convert_one(m, msgtype):
        if msgtype == "sensor_msgs/msg/Image":
            return RawImage(
                timestamp=ts(m.header.stamp),
                frame_id=m.header.frame_id,
                width=m.width,
                height=m.height,
                encoding=m.encoding,
                step=m.step,
                data=m.data.tobytes(),
            )
        if msgtype == "sensor_msgs/msg/CameraInfo":
            return CameraCalibration(
                timestamp=ts(m.header.stamp),
                frame_id=m.header.frame_id,
                width=m.width,
                height=m.height,
                K=list(m.k),
            )
        if msgtype == "sensor_msgs/msg/PointCloud2":
            fields = [
                PackedElementField(name=f.name, offset=f.offset, type=FOXGLOVE_NUMERIC[f.datatype])
                for f in m.fields
            ]
            return PointCloud(
                timestamp=ts(m.header.stamp),
                frame_id=m.header.frame_id,
                point_stride=m.point_step,
                fields=fields,
                data=m.data.tobytes(),
            )
        if msgtype == "tf2_msgs/msg/TFMessage":
            return FrameTransforms(transforms=[tf(t) for t in m.transforms])
        return None  # the frame topic: a Foxglove file has none

    store = typestore()
    with Reader(bag) as r, open(out, "wb") as f:
        w = ProtobufWriter(f)
        for conn, log_ns, raw in r.messages():
            pb = convert_one(store.deserialize_cdr(raw, conn.msgtype), conn.msgtype)
            if pb is not None:
                w.write_message(conn.topic, pb, log_time=log_ns, publish_time=log_ns)
        w.finish()
    return out


@pytest.fixture(scope="module")
def foxglove(robot, tmp_path_factory):
    """(the robot bag as a Foxglove MCAP file, the user's YAML without a frame topic)."""
    pytest.importorskip("foxglove_schemas_protobuf")
    pytest.importorskip("mcap_protobuf")
    _, _, bag, topics = robot
    root = tmp_path_factory.mktemp("foxglove")
    text = _yaml(root, topics.read_text().replace("frame_topic: /sparc/sample", "frame_topic: null"))
    return _foxglove_mcap(bag, root / "robot.mcap"), text


def test_foxglove_mcap_reads_as_the_robot_bag(robot, foxglove):
    """The robot bag as Foxglove protobuf messages gives the same frames as the ROS bag."""
    bag, (fox, text) = robot[2], foxglove
    cfg = SpaRCConfig()
    sources = [open_recording(p, config=cfg, format="rosbag2", topics=text) for p in (bag, fox)]
    a, b = (list(s) for s in sources)
    for s in sources:
        s.close()
    assert len(a) == len(b) == 2
    for fa, fb in zip(a, b):
        assert (fa.timestamp_us, fa.scene_start) == (fb.timestamp_us, fb.scene_start)
        assert fb.error is None and _issues(fa) == _issues(fb)
        assert np.array_equal(fa.ego2global, fb.ego2global)
        for ca, cb in zip(fa.cameras, fb.cameras):
            assert np.array_equal(ca.data, cb.data) and ca.image_size == cb.image_size
            for m in ("intrinsic", "sensor2ego", "ego2global"):
                assert np.array_equal(getattr(ca, m), getattr(cb, m)), (ca.channel, m)
        assert [(r.channel, r.timestamp_us) for r in fa.radars] == [
            (r.channel, r.timestamp_us) for r in fb.radars
        ]
        for ra, rb in zip(fa.radars, fb.radars):
            assert np.array_equal(ra.data, rb.data) and np.array_equal(ra.sensor2ego, rb.sensor2ego)


def test_foxglove_mcap_cut_short_is_a_typed_error(foxglove, tmp_path):
    fox, text = foxglove
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(fox.read_bytes()[: fox.stat().st_size // 2])
    with pytest.raises(RecordingError, match="cut short"):
        open_recording(cut, config=SpaRCConfig(), format="rosbag2", topics=text)


def test_foxglove_mcap_calibration_is_found_by_the_images_frame_id(robot, foxglove, tmp_path):
    """A YAML whose info topics are not in the file: each camera takes the CameraCalibration whose
    frame_id is its images', as the ROS bag's CameraInfo, and the source notes it."""
    fox, text = foxglove
    text = text.read_text().replace("/camera_info}", "/calibration}")  # topics the file does not have
    source = open_recording(fox, config=SpaRCConfig(), format="mcap-foxglove", topics=_yaml(tmp_path, text))
    first = next(iter(source))
    notes = source.notes
    source.close()
    assert any("no CameraInfo on /sensing/camera/camera0/calibration" in n for n in notes), notes
    for ca, cb in zip(robot[1][0].cameras, first.cameras):
        assert np.array_equal(ca.intrinsic, cb.intrinsic) and ca.image_size == cb.image_size


def test_format_mcap_foxglove_refuses_a_ros_bag_saying_why(robot, foxglove):
    _, text = foxglove
    with pytest.raises(RecordingError, match="not a Foxglove protobuf MCAP file: it is not one .mcap file"):
        open_recording(robot[2], config=SpaRCConfig(), format="mcap-foxglove", topics=text)
    (storage,) = robot[2].glob("*.mcap")
    with pytest.raises(RecordingError, match="metadata.yaml lies beside it"):
        open_recording(storage, config=SpaRCConfig(), format="mcap-foxglove", topics=text)


def test_robot_bag_and_its_foxglove_mcap_detect_as_the_folder(robot, foxglove, dummy_export):
    """Detections (stand-in graphs) of the folder and of the robot bag with the user's YAML: equal to
    float32 rounding of the tf tree's products (inputs to ~1e-5, which the stand-in decoder's feature
    means amplify to ~1e-4 in scores). The same drive as a Foxglove MCAP (no frame topic: the first
    camera's images trigger the frames) detects exactly as the bag read without its frame topic."""
    from sparc.runtime import Detector

    bag, topics = robot[2], robot[3]
    fox, fox_topics = foxglove
    with Detector.from_export(dummy_export, schedule="sequential", providers=("cpu",)) as det:
        runs = []
        for path, kw in (
            (bag.parent / "rec", {}),
            (bag, {"format": "rosbag2", "topics": topics}),
            (bag, {"format": "rosbag2", "topics": fox_topics}),
            (fox, {"format": "mcap-foxglove", "topics": fox_topics}),
        ):
            det.reset()
            runs.append(list(det.run(open_recording(path, config=det, **kw))))
    folder, rosbag, triggered, mcap = runs
    assert len(folder) == len(mcap) == 2 and sum(len(d.scores) for d in folder) > 0
    for a, b in zip(folder, rosbag):
        assert a.status == b.status and np.array_equal(a.labels, b.labels)
        np.testing.assert_allclose(b.scores, a.scores, rtol=0, atol=1e-3)
        np.testing.assert_allclose(b.boxes, a.boxes, rtol=0, atol=1e-3)
    for b, c in zip(triggered, mcap):
        assert np.array_equal(b.scores, c.scores) and np.array_equal(b.boxes, c.boxes)
