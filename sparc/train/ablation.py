"""Sensor ablations of a torch model on a recording: what each sensor contributes.

Each `SensorAblation` edits every frame the way a failing rig would: radars removed (all of them, or
named ones: their sweeps are gone, as when a radar drops off the bus), cameras missing (the runtime's
convention for a camera absent from the tables: a zero image with an all-zero ego2img, so no point
projects into it) or cameras mid-grey (a uint8 128 image with the calibration kept: the network sees
the rig but no picture). `predict_ablations` runs every ablation over the same frames in one pass, each
with its own temporal memory, and computes the camera backbone once per distinct image set: a frame's
features are shared by every ablation that keeps its images, and the grey and zero images' features are
computed once per run (the backbone treats each camera on its own in eval mode, so a camera slot's
features depend on that camera's image only).

Scored with the project's nuScenes detection metrics (equal to the devkit's DetectionEval), with the
translation error per class and against the ground truth's radar point count (`ate_by_radar_points`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from sparc.runtime.eval.metrics import load_ground_truth
from sparc.runtime.io.load import load_frame
from sparc.runtime.postprocess.boxes import to_submission_boxes
from sparc.runtime.preprocess.memory import MemoryState
from sparc.train.data import TrainFrames

GREY = 128  # the mid-grey pixel value of a "cameras mid-grey" ablation (uint8, every channel)
CAMERA_OUTPUTS = ("img_feats_s16", "img_feats_s32")  # the camera backbone's outputs (sparc.spec)


@dataclass(frozen=True)
class SensorAblation:
    """One way of taking sensors away; every field empty is the full model."""

    name: str
    drop_all_radars: bool = False  # every radar sweep of every frame removed
    drop_radars: tuple[str, ...] = ()  # these radar channels' sweeps removed
    missing_cameras: tuple[str, ...] = ()  # these cameras absent (zero image, zero ego2img)
    grey_cameras: bool = False  # every image mid-grey, calibration kept

    @property
    def keeps_images(self) -> bool:
        return not self.grey_cameras and not self.missing_cameras


# the ablation table of checkpoints/README.md: full, no radar, grey cameras, one camera, one radar
ABLATIONS = (
    SensorAblation("full"),
    SensorAblation("no radar", drop_all_radars=True),
    SensorAblation("cameras mid-grey", grey_cameras=True),
    SensorAblation("no CAM_FRONT", missing_cameras=("CAM_FRONT",)),
    SensorAblation("no RADAR_FRONT", drop_radars=("RADAR_FRONT",)),
)


def edit_frame(frame, ablation: SensorAblation):
    """The loaded frame as this ablation's rig delivers it (cameras missing, radars removed)."""
    radars = (
        [] if ablation.drop_all_radars else [r for r in frame.radars if r.channel not in ablation.drop_radars]
    )
    cameras = [None if c is not None and c.channel in ablation.missing_cameras else c for c in frame.cameras]
    return dataclasses.replace(frame, cameras=cameras, radars=radars)


class _CameraFeatures:
    """The backbone's outputs per image set, computed once: a frame's real images, the grey images and
    the zero image (a missing camera) are each run once and reused."""

    def __init__(self, model, height: int, width: int):
        self.model, self.shape = model, (model.cfg.num_cams, height, width, 3)
        self._const: dict[int, dict[str, torch.Tensor]] = {}

    def _run(self, images: np.ndarray) -> dict[str, torch.Tensor]:
        outs = self.model.stage("camera_backbone")(torch.from_numpy(images))
        return dict(zip(CAMERA_OUTPUTS, outs))

    def constant(self, value: int) -> dict[str, torch.Tensor]:
        """Features of every camera showing a constant `value` image."""
        if value not in self._const:
            self._const[value] = self._run(np.full(self.shape, value, np.uint8))  # (N_cam, H, W, 3)
        return self._const[value]

    def for_ablation(self, real: dict, ablation: SensorAblation, camera_names) -> dict[str, torch.Tensor]:
        if ablation.grey_cameras:
            return self.constant(GREY)
        if not ablation.missing_cameras:
            return real
        zero, out = self.constant(0), {k: v.clone() for k, v in real.items()}
        for i, name in enumerate(camera_names):
            if name in ablation.missing_cameras:
                for k in out:
                    out[k][i] = zero[k][i]  # (C, h, w) of camera slot i
        return out


@torch.no_grad()
def predict_ablations(model, frames: TrainFrames, ablations=ABLATIONS) -> dict[str, dict[str, list[dict]]]:
    """{ablation name: {sample token: submission boxes}} for every frame of `frames`, memory carried per
    ablation, in time order."""
    model.eval()
    spec = model.specs["fusion_decoder"]
    memories = {a.name: MemoryState(spec) for a in ablations}
    results: dict[str, dict[str, list[dict]]] = {a.name: {} for a in ablations}
    cameras = None
    for frame in frames.frames:
        loaded = load_frame(frame)
        cam = frames.camera(loaded)
        cameras = cameras or _CameraFeatures(model, *cam.images.shape[1:3])
        real = cameras._run(cam.images) if any(a.keeps_images or a.missing_cameras for a in ablations) else {}
        for a in ablations:
            edited = edit_frame(loaded, a)
            ego2img = frames.camera(edited).ego2img if a.missing_cameras else cam.ego2img
            arrays = {"ego2img": ego2img, **frames.radar(edited).arrays}
            feeds, _ = memories[a.name].feeds(frame)
            named = {k: torch.from_numpy(v) for k, v in {**arrays, **feeds}.items()}
            named.update(cameras.for_ablation(real, a, model.cfg.camera_names))
            state = {s: named.pop(s) for s, _ in memories[a.name].pairs}
            dets, new_state = model(named, state)
            memories[a.name].commit(
                frame, {o: new_state[s].float().numpy() for s, o in memories[a.name].pairs}
            )
            out = {k: v.float().numpy() if v.is_floating_point() else v.numpy() for k, v in dets.items()}
            boxes, _ = to_submission_boxes(out, frame.ref2global, frame.sample_token, model.cfg.class_names)
            results[a.name][frame.sample_token] = boxes
    return results


# radar point count bins of the ground truth for `ate_by_radar_points`: [lo, hi) of num_radar_pts
RADAR_POINT_BINS = ((0, 1), (1, 3), (3, 6), (6, 10**9))
MATCH_SCORE = 0.3  # predictions at or above this score are matched for the per-bin ATE and recall
MATCH_DISTANCE = 2.0  # m, centre distance of a match (the devkit's TP threshold)


def _bin_label(lo: int, hi: int) -> str:
    return f"{lo}+" if hi >= 10**9 else (f"{lo}" if hi == lo + 1 else f"{lo}-{hi - 1}")


def ate_by_radar_points(results: dict[str, list[dict]], dataroot, version: str, split: str) -> list[dict]:
    """Per radar-point bin of the GT boxes: GT count, recall (and recall ignoring the class) and mean
    centre error of the matches (greedy by score, same class, centre within MATCH_DISTANCE, predictions
    scoring >= MATCH_SCORE), and that error's mean absolute parts along and across the GT box's heading:
    a radar that sees the sensor-facing surface misplaces a centre along the object, a camera's depth
    along the line of sight."""
    gt = load_ground_truth(dataroot, version, split)
    errors = {b: [] for b in RADAR_POINT_BINS}  # per match: (distance, |along|, |across|) metres
    counts = dict.fromkeys(RADAR_POINT_BINS, 0)
    found_any = dict.fromkeys(RADAR_POINT_BINS, 0)  # matched when the class is not asked for
    for token in gt.sample_tokens:
        g = gt.boxes[token]
        points = g.radar_points if g.radar_points is not None else np.zeros(len(g), np.int64)
        bins = [next(b for b in RADAR_POINT_BINS if b[0] <= p < b[1]) for p in points]
        for b in bins:
            counts[b] += 1
        for j, offset in _matches(g, results.get(token, [])):
            errors[bins[j]].append((float(np.hypot(*offset)), *_heading_parts(offset, float(g.yaw[j]))))
        for j, _ in _matches(g, results.get(token, []), same_class=False):
            found_any[bins[j]] += 1
    return [_bin_row(b, counts[b], errors[b], found_any[b]) for b in RADAR_POINT_BINS]


def _matches(g, preds: list[dict], same_class: bool = True):
    """(GT index, prediction - GT centre offset [2] metres) of each greedy match in one sample."""
    taken = np.zeros(len(g), bool)
    for p in sorted(
        (p for p in preds if p["detection_score"] >= MATCH_SCORE), key=lambda p: -p["detection_score"]
    ):
        offset = np.asarray(p["translation"][:2]) - g.translation[:, :2]  # (n_gt, 2)
        d = np.linalg.norm(offset, axis=1)  # (n_gt,)
        d[taken | ((g.names != p["detection_name"]) & same_class)] = np.inf
        j = int(np.argmin(d)) if len(d) else -1
        if j >= 0 and d[j] < MATCH_DISTANCE:
            taken[j] = True
            yield j, offset[j]


def _heading_parts(offset: np.ndarray, yaw: float) -> tuple[float, float]:
    """|along|, |across| the heading `yaw` of a centre offset [2] (metres)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return abs(offset[0] * c + offset[1] * s), abs(-offset[0] * s + offset[1] * c)


def _bin_row(
    b: tuple[int, int], count: int, errors: list[tuple[float, float, float]], found_any: int
) -> dict:
    e = np.asarray(errors, float).reshape(-1, 3)  # (matches, 3): distance, along, across
    mean = e.mean(axis=0) if len(e) else np.full(3, np.nan)
    return {
        "radar_points": _bin_label(*b),
        "gt_boxes": count,
        "recall": len(e) / count if count else float("nan"),
        # a box found at its place under another class name: misclassified, not missed
        "recall_any_class": found_any / count if count else float("nan"),
        "ate_m": float(mean[0]),
        "along_m": float(mean[1]),
        "across_m": float(mean[2]),
    }
