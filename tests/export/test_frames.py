"""Validation frames (sparc.export.frames): a model is validated on frames of its own rig, read with the
config's sweeps per radar, as the runtime reads them."""

from __future__ import annotations

import pytest

from sparc.config import reduced_config
from sparc.export.frames import FramesError, generated_format, recording_frames, table_format


def test_a_truckscenes_model_is_validated_on_generated_truckscenes_frames():
    cfg = reduced_config("truckscenes", max_radar_points=1024, radar_sweeps=2)
    frames, _ = recording_frames(cfg, None, num_frames=3)
    assert generated_format(cfg) == "truckscenes" and len(frames) == 3
    assert frames[0]["images"].shape == (4, *cfg.image_size, 3) and frames[0]["images"].any()
    assert all(f["radar_valid"].sum() > 0 for f in frames)


def _oldest_point_age(sweeps: int) -> float:
    """Seconds before its keyframe of the oldest radar point of the last validation frame."""
    cfg = reduced_config("truckscenes", max_radar_points=1024, radar_sweeps=sweeps)
    frames, _ = recording_frames(cfg, None, num_frames=3)
    return float(frames[-1]["radar_points"][frames[-1]["radar_valid"], 6].max())  # column 6: dt


def test_validation_frames_accumulate_the_configs_sweeps_per_radar():
    period = 1 / 20  # TruckScenes radars sweep at 20 Hz; a keyframe sweep is within period / 2 of its sample
    assert _oldest_point_age(1) < period / 2 and _oldest_point_age(2) >= period


def test_a_rig_no_generated_format_has_names_what_to_pass():
    cfg = reduced_config("tiny", camera_names=("A", "B", "C", "D", "E", "F"))
    with pytest.raises(FramesError, match="--validate-data"):
        generated_format(cfg)


def test_table_format_tells_truckscenes_tables_from_nuscenes_ones(tmp_path):
    (tmp_path / "ego_motion_cabin.json").write_text("[]")
    assert table_format(tmp_path) == "truckscenes" and table_format(tmp_path / "none") == "nuscenes"
