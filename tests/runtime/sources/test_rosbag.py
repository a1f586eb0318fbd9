"""ROS 2 bags as recordings: sparc-convert's bag reads back as the same frames as its folder."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from sparc.config import SpaRCConfig  # noqa: E402
from sparc.runtime.errors import RecordingError  # noqa: E402
from sparc.runtime.preprocess.radar import RadarPreprocessor  # noqa: E402
from sparc.runtime.recording import open_recording  # noqa: E402
from sparc.runtime.ros.convert import convert  # noqa: E402
from sparc.runtime.sources.rosbag import MissingFieldError, TopicMappingError  # noqa: E402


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
        pa, pb = radar(a), radar(b)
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
    import sparc.runtime.sources.rosbag as rb

    _, bag = rec_and_bag
    monkeypatch.setattr(rb, "CAMERA_TOLERANCE_US", 0)  # only the trigger camera's own image is near enough
    src = rb.RosbagSource(bag, rb.TopicMapping.from_dict({**_mapping_dict(), "frame_topic": None}))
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
    from sparc.runtime.ros.convert import ConvertError
    from sparc.synth import make_recording

    make_recording(tmp_path / "rec", scenes=1, frames=1, seed=2)
    jpg = next((tmp_path / "rec" / "samples" / "CAM_BACK").glob("*.jpg"))
    jpg.unlink()
    with pytest.raises(ConvertError, match="CAM_BACK image"):
        convert(tmp_path / "rec", "v1.0-mini", tmp_path / "bag")
