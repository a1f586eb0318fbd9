"""The synthetic nuScenes-format recording: the official devkit loads and evaluates it, chains and poses are
consistent, rendered objects sit where the calibration projects their boxes, radar Doppler matches the
objects, and every listed fault is really broken."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from nuscenes.eval.common.config import config_factory
from nuscenes.eval.detection.evaluate import DetectionEval
from nuscenes.eval.detection.utils import category_to_detection_name
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.geometry_utils import view_points
from pyquaternion import Quaternion

from sparc.runtime.sources.pcd import PcdError, default_radar_filter, read_nuscenes_radar_pcd
from sparc.runtime.sources.synthetic import (
    FAULT_KINDS,
    FAULT_SCENE,
    GROUND_BGR,
    OBJECT_CLASSES,
    SKY_BGR,
    SPLIT_MAIN,
    TABLES,
    main,
    make_recording,
)

VERSION = "v1.0-mini"


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> tuple[dict, NuScenes]:
    root = tmp_path_factory.mktemp("rec")
    info = make_recording(root, scenes=1, frames=3, seed=0, faults=True, version=VERSION)
    return info, NuScenes(VERSION, str(root), verbose=False)


def _faulty_files(info: dict) -> set[str]:
    return {f["file"] for f in info["faults"]}


def test_devkit_loads_every_table_and_each_sample_has_all_12_channels(rec):
    info, nusc = rec
    assert sorted(s["name"] for s in nusc.scene) == ["scene-0001", FAULT_SCENE]
    assert all(len(getattr(nusc, t)) > 0 for t in TABLES)
    assert all(len(s["data"]) == 12 for s in nusc.sample)


def test_sample_data_chains_are_time_ordered_with_consistent_prev_next(rec):
    _, nusc = rec
    chains = defaultdict(list)
    for sd in nusc.sample_data:
        scene = nusc.get("sample", sd["sample_token"])["scene_token"]
        chains[(scene, sd["channel"])].append(sd)
    assert len(chains) == 2 * 12
    for records in chains.values():
        heads = [r for r in records if r["prev"] == ""]
        assert len(heads) == 1
        walk = [heads[0]]
        while walk[-1]["next"]:
            nxt = nusc.get("sample_data", walk[-1]["next"])
            assert nxt["prev"] == walk[-1]["token"]
            walk.append(nxt)
        assert len(walk) == len(records)
        assert all(a["timestamp"] < b["timestamp"] for a, b in zip(walk, walk[1:]))


def test_keyframe_flags_folders_and_sensor_rates_match_nuscenes(rec):
    _, nusc = rec
    for sd in nusc.sample_data:
        key = nusc.get("sample", sd["sample_token"])["data"][sd["channel"]] == sd["token"]
        assert sd["is_key_frame"] == key
        assert sd["filename"].startswith(("samples/" if key else "sweeps/") + sd["channel"] + "/")
    for channel, hz in (("CAM_FRONT", 12.0), ("RADAR_FRONT", 13.0)):
        times = sorted(sd["timestamp"] for sd in nusc.sample_data if sd["channel"] == channel
                       and nusc.get("sample", sd["sample_token"])["scene_token"] == nusc.scene[0]["token"])
        assert np.median(np.diff(times)) == pytest.approx(1e6 / hz, rel=0.01)
    samples = sorted(s["timestamp"] for s in nusc.sample if s["scene_token"] == nusc.scene[0]["token"])
    assert np.diff(samples).tolist() == [500_000] * (len(samples) - 1)


def test_every_sample_data_has_an_ego_pose_at_its_own_timestamp_far_from_the_origin(rec):
    _, nusc = rec
    for sd in nusc.sample_data:
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        assert pose["timestamp"] == sd["timestamp"]
        assert 500.0 < pose["translation"][0] < 2000.0 and 500.0 < pose["translation"][1] < 2000.0


def test_annotations_are_detection_classes_with_valid_attribute_visibility_and_points(rec):
    _, nusc = rec
    attributes = {a["token"] for a in nusc.attribute}
    visibilities = {v["token"] for v in nusc.visibility}
    names = set()
    for ann in nusc.sample_annotation:
        names.add(category_to_detection_name(ann["category_name"]))
        assert len(ann["attribute_tokens"]) <= 1 and set(ann["attribute_tokens"]) <= attributes
        assert ann["visibility_token"] in visibilities
        assert ann["num_lidar_pts"] > 0 and ann["num_radar_pts"] >= 0
    assert names == set(OBJECT_CLASSES)
    assert sum(a["num_radar_pts"] > 0 for a in nusc.sample_annotation) > len(nusc.sample_annotation) // 3


def test_same_seed_gives_identical_tables_and_radar_files_and_another_seed_does_not(tmp_path):
    def snapshot(root: Path) -> dict[str, bytes]:
        files = sorted((root / VERSION).glob("*.json")) + sorted(root.glob("s*/RADAR_*/*.pcd"))
        return {str(f.relative_to(root)): f.read_bytes() for f in files}

    runs = [snapshot(Path(make_recording(tmp_path / name, scenes=1, frames=1, seed=seed)["dataroot"]))
            for name, seed in (("a", 3), ("b", 3), ("c", 4))]
    assert len(runs[0]) > 13 and runs[0] == runs[1]
    assert runs[0][f"{VERSION}/sample_annotation.json"] != runs[2][f"{VERSION}/sample_annotation.json"]


def _palette() -> tuple[list[str], np.ndarray]:
    names = [*OBJECT_CLASSES, "sky", "ground"]
    colours = [c.colour for c in OBJECT_CLASSES.values()] + [SKY_BGR, GROUND_BGR]
    return names, np.array(colours, np.float64)


def test_annotated_box_centre_projects_onto_pixels_of_that_objects_colour(rec):
    """The devkit's own transforms put each box centre on its rendered object (or a nearer one)."""
    info, nusc = rec
    names, colours = _palette()
    own, checked = 0, 0
    for sample in nusc.sample:
        for channel, token in sample["data"].items():
            sd = nusc.get("sample_data", token)
            if sd["sensor_modality"] != "camera" or sd["filename"] in _faulty_files(info):
                continue
            path, boxes, k = nusc.get_sample_data(token)
            img = cv2.imread(path)
            depth = {b.token: float(np.linalg.norm(b.center)) for b in boxes}
            for box in boxes:
                u, v = view_points(box.center[:, None], k, normalize=True)[:2, 0]
                if box.center[2] < 1.0 or not (2 <= u < img.shape[1] - 2 and 2 <= v < img.shape[0] - 2):
                    continue
                patch = img[int(v) - 1:int(v) + 2, int(u) - 1:int(u) + 2].reshape(-1, 3).mean(0)
                seen = names[int(np.argmin(np.abs(colours - patch).max(axis=1)))]
                expected = category_to_detection_name(nusc.get("sample_annotation", box.token)["category_name"])
                checked += 1
                if seen == expected:
                    own += 1
                    continue
                # Otherwise a nearer annotated object of the seen class must hide it.
                nearer = [category_to_detection_name(box2.name) for box2 in boxes if depth[box2.token] < depth[box.token]]
                assert seen in nearer, f"{channel}: centre of {expected} shows {seen}"
    assert checked >= 30 and own / checked > 0.85


def _global_radar(nusc: NuScenes, token: str) -> tuple[np.ndarray, np.ndarray]:
    """Filtered points of a radar sample_data: global xy (n, 2) and global compensated velocity (n, 2)."""
    sd = nusc.get("sample_data", token)
    pts = read_nuscenes_radar_pcd(Path(nusc.dataroot) / sd["filename"])
    pts = pts[default_radar_filter(pts)]
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    rot = Quaternion(pose["rotation"]).rotation_matrix @ Quaternion(cs["rotation"]).rotation_matrix
    xyz = pts[:, :3].astype(np.float64) @ rot.T + (Quaternion(pose["rotation"]).rotation_matrix
                                                   @ np.array(cs["translation"]) + pose["translation"])
    vel = np.concatenate([pts[:, 8:10], np.zeros((len(pts), 1))], 1).astype(np.float64) @ rot.T
    return xyz[:, :2], vel[:, :2]


def test_radar_points_inside_moving_boxes_carry_the_boxes_velocity(rec):
    info, nusc = rec
    matched = 0
    for sample in nusc.sample:
        scene = nusc.get("scene", sample["scene_token"])
        if scene["name"] == FAULT_SCENE:
            continue
        anns = [nusc.get("sample_annotation", t) for t in sample["anns"]]
        for channel, token in sample["data"].items():
            if not channel.startswith("RADAR"):
                continue
            xy, vel = _global_radar(nusc, token)
            for ann in anns:
                v_box = nusc.box_velocity(ann["token"])[:2]
                if np.linalg.norm(v_box) < 1.0:
                    continue
                yaw = Quaternion(ann["rotation"]).yaw_pitch_roll[0]
                rel = (xy - np.array(ann["translation"][:2])) @ np.array(
                    [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])  # (n, 2) box frame
                inside = (np.abs(rel[:, 0]) < ann["size"][1] * 0.4) & (np.abs(rel[:, 1]) < ann["size"][0] * 0.4)
                for v in vel[inside]:
                    assert np.linalg.norm(v - v_box) < 0.5
                    matched += 1
    assert matched >= 10


def test_every_radar_sweep_has_points_the_default_filters_keep_and_drop(rec):
    info, nusc = rec
    broken = _faulty_files(info)
    for sd in nusc.sample_data:
        if sd["sensor_modality"] == "radar" and sd["filename"] not in broken:
            mask = default_radar_filter(read_nuscenes_radar_pcd(Path(nusc.dataroot) / sd["filename"]))
            assert 0 < mask.sum() < len(mask)


def test_fault_manifest_lists_each_kind_once_and_each_file_is_broken_that_way(rec):
    info, nusc = rec
    root = Path(nusc.dataroot)
    manifest = json.loads((root / "faults.json").read_text())
    assert manifest == info["faults"] and sorted(f["kind"] for f in manifest) == sorted(FAULT_KINDS)
    usual = np.median([len(read_nuscenes_radar_pcd(root / sd["filename"])) for sd in nusc.sample_data
                       if sd["channel"] == "RADAR_FRONT" and sd["is_key_frame"]
                       and sd["filename"] not in _faulty_files(info)])
    for f in manifest:
        sd = nusc.get("sample_data", f["sample_data_token"])
        assert sd["filename"] == f["file"] and sd["sample_token"] == f["sample_token"] and sd["is_key_frame"]
        assert nusc.get("scene", nusc.get("sample", f["sample_token"])["scene_token"])["name"] == FAULT_SCENE
        path = root / f["file"]
        kind = f["kind"]
        if kind == "missing_jpeg":
            assert not path.exists()
        elif kind == "truncated_jpeg":
            assert path.read_bytes()[:2] == b"\xff\xd8" and not path.read_bytes().endswith(b"\xff\xd9")
        elif kind == "wrong_size_jpeg":
            assert cv2.imread(str(path)).shape == (450, 800, 3)
        elif kind == "truncated_pcd":
            with pytest.raises(PcdError, match="truncated"):
                read_nuscenes_radar_pcd(path)
        else:
            pts = read_nuscenes_radar_pcd(path)
            if kind == "nan_pcd":
                assert np.isnan(pts).any(axis=1).sum() >= 1 and not np.isnan(pts[0]).any()
            elif kind == "empty_pcd":
                assert pts.shape == (0, 18)
            else:
                assert kind == "oversized_pcd" and len(pts) >= 20 * usual and default_radar_filter(pts).sum() > 2048


def test_devkit_detection_eval_scores_the_ground_truth_as_perfect(rec, tmp_path):
    _, nusc = rec
    results = {}
    for sample in nusc.sample:
        boxes = []
        for t in sample["anns"]:
            ann = nusc.get("sample_annotation", t)
            attr = nusc.get("attribute", ann["attribute_tokens"][0])["name"] if ann["attribute_tokens"] else ""
            boxes.append({"sample_token": sample["token"], "translation": ann["translation"], "size": ann["size"],
                          "rotation": ann["rotation"], "velocity": nusc.box_velocity(t)[:2].tolist(),
                          "detection_name": category_to_detection_name(ann["category_name"]),
                          "detection_score": 0.9, "attribute_name": attr})
        results[sample["token"]] = boxes
    meta = {"use_camera": True, "use_lidar": False, "use_radar": True, "use_map": False, "use_external": False}
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"meta": meta, "results": results}))
    ev = DetectionEval(nusc, config_factory("detection_cvpr_2019"), str(path), eval_set=SPLIT_MAIN,
                       output_dir=str(tmp_path), verbose=False)
    metrics, _ = ev.evaluate()
    assert metrics.mean_ap > 0.99


def test_cli_writes_a_recording_and_rejects_bad_arguments(tmp_path, capsys):
    assert main([str(tmp_path / "r"), "--scenes", "1", "--frames", "1", "--version", "v9"]) == 0
    assert (tmp_path / "r" / "v9" / "sample.json").exists() and "wrote 1 scenes" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main([str(tmp_path / "bad"), "--frames", "0"])
