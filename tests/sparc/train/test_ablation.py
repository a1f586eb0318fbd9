"""Sensor ablations: frames edited as a failing rig delivers them, features shared exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sparc.config import reduced_config
from sparc.model import build_model
from sparc.runtime.eval.metrics import load_ground_truth
from sparc.runtime.io.frame import CameraRecord, Frame, RadarSweepRecord
from sparc.train.ablation import (
    SensorAblation,
    _heading_parts,
    ate_by_radar_points,
    edit_frame,
    predict_ablations,
)
from sparc.train.data import TrainFrames
from sparc.train.evaluate import predict

from .conftest import FAST_MODEL, SPLIT

pytestmark = pytest.mark.unit


def _frame(cameras=("CAM_FRONT", "CAM_BACK"), radars=("RADAR_FRONT", "RADAR_BACK_LEFT")) -> Frame:
    eye = np.eye(4)
    cams = [CameraRecord(c, f"{c}.jpg", 0, np.eye(3), eye, eye) for c in cameras]
    sweeps = [RadarSweepRecord(r, f"{r}.pcd", 0, eye, eye, True) for r in radars]
    return Frame("scene", "st", "s", 0, True, 0, eye, eye, cameras=cams, radars=sweeps)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model(reduced_config("tiny", **FAST_MODEL))


def test_no_radar_removes_every_sweep_and_keeps_the_cameras():
    edited = edit_frame(_frame(), SensorAblation("x", drop_all_radars=True))
    assert edited.radars == [] and [c.channel for c in edited.cameras] == ["CAM_FRONT", "CAM_BACK"]


def test_a_dropped_radar_loses_only_its_own_sweeps():
    edited = edit_frame(_frame(), SensorAblation("x", drop_radars=("RADAR_FRONT",)))
    assert [r.channel for r in edited.radars] == ["RADAR_BACK_LEFT"]


def test_a_missing_camera_becomes_an_absent_slot_in_its_place():
    edited = edit_frame(_frame(), SensorAblation("x", missing_cameras=("CAM_BACK",)))
    assert edited.cameras[0].channel == "CAM_FRONT" and edited.cameras[1] is None


def test_a_camera_slots_features_depend_on_its_own_image_only(model):
    rng = np.random.default_rng(0)
    h, w = model.cfg.image_size
    a = rng.integers(0, 255, (2, h, w, 3), dtype=np.uint8)  # (N_cam, H, W, 3)
    b = a.copy()
    b[1] = 0
    with torch.no_grad():
        fa, fb = (model.stage("camera_backbone")(torch.from_numpy(x)) for x in (a, b))
    for x, y in zip(fa, fb):
        assert torch.equal(x[0], y[0]) and not torch.equal(x[1], y[1])


@pytest.fixture(scope="module")
def frames(model, recording):
    return TrainFrames(str(recording), "v1.0-mini", SPLIT, model.cfg, cache_frames=0, with_targets=False)


@pytest.fixture(scope="module")
def plain(model, frames):
    return predict(model, frames)


def test_the_full_ablation_equals_the_plain_evaluation(model, frames, plain):
    ablated = predict_ablations(
        model, frames, (SensorAblation("full"), SensorAblation("grey", grey_cameras=True))
    )
    assert ablated["full"] == plain and ablated["grey"] != plain


def test_ate_by_radar_points_counts_every_gt_box_once(plain, recording):
    gt = load_ground_truth(recording, "v1.0-mini", SPLIT)
    bins = ate_by_radar_points(plain, recording, "v1.0-mini", SPLIT)
    assert sum(b["gt_boxes"] for b in bins) == sum(len(b) for b in gt.boxes.values())


def test_heading_parts_split_an_offset_along_and_across_the_box():
    along, across = _heading_parts(np.array([1.0, 2.0]), np.pi / 2)  # heading +y
    assert np.isclose(along, 2.0) and np.isclose(across, 1.0)


def test_predictions_moved_along_their_boxes_show_as_along_heading_error(recording):
    gt = load_ground_truth(recording, "v1.0-mini", SPLIT)
    moved = {}  # every GT box predicted 0.5 m ahead of its centre and 0.2 m to its left
    for token, g in gt.boxes.items():
        c, s = np.cos(g.yaw), np.sin(g.yaw)  # (n,)
        xy = g.translation[:, :2] + 0.5 * np.stack([c, s], 1) + 0.2 * np.stack([-s, c], 1)  # (n, 2)
        moved[token] = [
            {"translation": [*xy[j], 0.0], "detection_score": 0.9, "detection_name": str(g.names[j])}
            for j in range(len(g))
        ]
    rows = [b for b in ate_by_radar_points(moved, recording, "v1.0-mini", SPLIT) if b["gt_boxes"]]
    assert rows and all(b["recall"] == 1.0 for b in rows)
    assert all(np.isclose(b["along_m"], 0.5) and np.isclose(b["across_m"], 0.2) for b in rows)


def test_boxes_found_under_another_class_count_only_in_the_any_class_recall(recording):
    gt = load_ground_truth(recording, "v1.0-mini", SPLIT)
    renamed = {  # every GT box predicted at its centre, under a name no GT box has
        token: [
            {"translation": [*g.translation[j, :2], 0.0], "detection_score": 0.9, "detection_name": "x"}
            for j in range(len(g))
        ]
        for token, g in gt.boxes.items()
    }
    rows = [b for b in ate_by_radar_points(renamed, recording, "v1.0-mini", SPLIT) if b["gt_boxes"]]
    assert rows and all(b["recall"] == 0.0 and b["recall_any_class"] == 1.0 for b in rows)
