"""nuScenes detection metrics (mAP, NDS, per-class AP, TP errors), torch-free and devkit-free
(`sparc.runtime.eval.metrics`, the `runtime/` folder via setup.py's package-dir mapping).

    from sparc.runtime.eval.metrics import load_ground_truth, evaluate
    gt = load_ground_truth(DATAROOT, "v1.0-mini", split="mini_val")
    m = evaluate(results, gt)               # results: {sample_token: [submission box, ...]} or a path
    print(m.nds, m.mean_ap, m.class_ap["car"], m.tp_errors["trans_err"])

The official definition (nuscenes-devkit 1.2 `DetectionEval` with `detection_cvpr_2019`), written
again so that an edge install can score its own runs:
- ground truth: the split's sample annotations whose category maps to a detection class, with at least
  one lidar or radar point, the devkit's `box_velocity` and attribute; predictions as submitted (at most
  500 per sample, every sample of the split present);
- both filtered to the class range (x/y distance of the centre from the sample's LIDAR_TOP keyframe ego
  position below 50/40/30 m), bicycles and motorcycles inside a bicycle rack dropped;
- per class and centre-distance threshold (0.5, 1, 2, 4 m in x/y): greedy matching in descending score
  order to the nearest unmatched GT of the class in the sample; precision interpolated at 101 recall
  points; AP = mean of (precision - 0.1)+ above recall 0.1, over (1 - 0.1);
- TP errors at 2 m (ATE, ASE = 1 - IoU of aligned boxes, AOE with period pi for barriers, AVE, AAE),
  cumulative means read at the interpolated confidences, averaged from recall 0.1 to the largest
  reached; traffic cones have no AOE/AVE/AAE and barriers no AVE/AAE (NaN); a class without matches 1;
- mAP = mean over classes and thresholds; NDS = (5 mAP + sum over the 5 TP metrics of
  max(0, 1 - mean error)) / 10, where a mean error of NaN counts as score 0.

tests/runtime/eval/test_metrics.py checks equality with the devkit's DetectionEval to 1e-6.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from sparc.runtime.errors import SparcRuntimeError
from sparc.runtime.eval.curves import TP_METRICS, ClassMatches, calc_ap, calc_tp, curves

# nuscenes-devkit's category_to_detection_name.
DETECTION_MAPPING = {
    "movable_object.barrier": "barrier",
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.construction": "construction_vehicle",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "movable_object.trafficcone": "traffic_cone",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
}
BIKE_RACK = "static_object.bicycle_rack"
MAX_VELOCITY_GAP_S = 1.5  # box_velocity's max_time_diff (doubled for the centred difference)


class MetricsError(SparcRuntimeError, ValueError):
    """A results file or recording the metric cannot score; the message says what is wrong."""


@dataclass(frozen=True)
class DetectionConfig:
    """The evaluation settings (defaults: nuscenes-devkit's detection_cvpr_2019)."""

    class_range: dict[str, float] = field(
        default_factory=lambda: {
            "car": 50,
            "truck": 50,
            "bus": 50,
            "trailer": 50,
            "construction_vehicle": 50,
            "pedestrian": 40,
            "motorcycle": 40,
            "bicycle": 40,
            "traffic_cone": 30,
            "barrier": 30,
        }
    )
    dist_ths: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    dist_th_tp: float = 2.0
    min_recall: float = 0.1
    min_precision: float = 0.1
    max_boxes_per_sample: int = 500
    mean_ap_weight: float = 5.0

    @property
    def class_names(self) -> tuple[str, ...]:
        return tuple(self.class_range)


@dataclass
class Boxes:
    """Boxes of one sample, in file/table order: translation (n, 3), size (n, 3) w, l, h, yaw (n,),
    velocity (n, 2), names, attributes, scores (predictions; GT: zeros), and for GT the annotation's
    num_radar_pts (n,) (None for predictions: not used by the metrics, by the ablation report)."""

    translation: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    velocity: np.ndarray
    names: np.ndarray
    attributes: list[str]
    scores: np.ndarray
    radar_points: np.ndarray | None = None

    @classmethod
    def from_rows(cls, rows: list[dict]) -> Boxes:
        return cls(
            translation=np.asarray([r["translation"] for r in rows], np.float64).reshape(-1, 3),
            size=np.asarray([r["size"] for r in rows], np.float64).reshape(-1, 3),
            yaw=np.asarray([quaternion_yaw(r["rotation"]) for r in rows], np.float64),
            velocity=np.asarray([r["velocity"][:2] for r in rows], np.float64).reshape(-1, 2),
            names=np.asarray([r["detection_name"] for r in rows], dtype=object),
            attributes=[r.get("attribute_name", "") for r in rows],
            scores=np.asarray([r.get("detection_score", 0.0) for r in rows], np.float64),
            radar_points=(
                np.asarray([r["num_radar_pts"] for r in rows], np.int64)
                if all("num_radar_pts" in r for r in rows)
                else None
            ),
        )

    def __len__(self) -> int:
        return len(self.yaw)

    def take(self, keep: np.ndarray) -> Boxes:
        idx = np.flatnonzero(keep)
        return Boxes(
            self.translation[idx],
            self.size[idx],
            self.yaw[idx],
            self.velocity[idx],
            self.names[idx],
            [self.attributes[i] for i in idx],
            self.scores[idx],
            None if self.radar_points is None else self.radar_points[idx],
        )


@dataclass
class GroundTruth:
    """The evaluated samples (in sample-table order) with their filtered GT boxes, ego x/y positions and
    bicycle racks (translation, size, rotation rows)."""

    sample_tokens: list[str]
    boxes: dict[str, Boxes]
    ego_xy: dict[str, np.ndarray]
    bike_racks: dict[str, list[dict]]
    num_annotations: int  # annotations of the evaluated samples before any filtering


@dataclass
class DetectionMetrics:
    """NDS, mAP, per-class AP (mean over thresholds), AP per class and threshold, TP errors per class
    and their means over classes (NaN-aware), the TP scores, and the box counts."""

    nds: float
    mean_ap: float
    class_ap: dict[str, float]
    label_aps: dict[str, dict[float, float]]
    class_tp: dict[str, dict[str, float]]
    tp_errors: dict[str, float]
    tp_scores: dict[str, float]
    num_gt: int
    num_pred: int
    samples: int

    def to_dict(self) -> dict:
        def num(x):
            return None if x is None or not np.isfinite(x) else float(x)

        return {
            "scorer": "sparc.runtime.eval.metrics",
            "NDS": self.nds,
            "mAP": self.mean_ap,
            "per_class_AP": {k: num(v) for k, v in self.class_ap.items()},
            "label_aps": {k: {str(t): num(a) for t, a in v.items()} for k, v in self.label_aps.items()},
            "tp_errors": {k: num(v) for k, v in self.tp_errors.items()},
            "per_class_tp": {k: {m: num(e) for m, e in v.items()} for k, v in self.class_tp.items()},
            "gt_boxes": self.num_gt,
            "pred_boxes": self.num_pred,
            "samples": self.samples,
        }


# --- geometry as the devkit computes it ----------------------------------------------------------
def quaternion_yaw(q) -> float:
    """Yaw of a (w, x, y, z) rotation: the angle of its rotated x axis in the x/y plane."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(np.asarray(q, np.float64))
    return float(np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z)))


def angle_diff(a: np.ndarray, b: np.ndarray, period: float) -> np.ndarray:
    """|a - b| wrapped into [0, pi] (period 2 pi) or [0, pi/2] (period pi, symmetric objects)."""
    d = np.mod(a - b + period / 2, period) - period / 2
    d = np.where(d > np.pi, d - 2 * np.pi, d)
    return np.abs(d)


def scale_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes aligned at the centre and in yaw: sizes (n, 3) each."""
    inter = np.prod(np.minimum(a, b), axis=-1)
    return inter / (np.prod(a, axis=-1) + np.prod(b, axis=-1) - inter)


def _in_box(point: np.ndarray, box: dict) -> bool:
    """Whether `point` (global) lies inside the rotated box (borders included), as points_in_box."""
    w, x, y, z = np.asarray(box["rotation"], np.float64) / np.linalg.norm(box["rotation"])
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    local = rot.T @ (point - np.asarray(box["translation"], np.float64))
    w_, l_, h_ = box["size"]
    return bool(abs(local[0]) <= l_ / 2 and abs(local[1]) <= w_ / 2 and abs(local[2]) <= h_ / 2)


# --- ground truth -------------------------------------------------------------------------------
def load_ground_truth(
    dataroot: str | os.PathLike,
    version: str,
    split: str | None = None,
    scenes: list[str] | None = None,
    config: DetectionConfig | None = None,
) -> GroundTruth:
    """The GT of a split (a splits.json name or an official one), of `scenes`, or of every scene.
    Raises MetricsError when the recording has no sample_annotation records for those samples."""
    from sparc.runtime.io.recording import source_class

    cfg = config or DetectionConfig()
    src = source_class("nuscenes")(dataroot, version, scenes=scenes, split=split, cameras=(), radars=())
    selected = set(src.scene_names)
    scene_token = {r["token"]: r["name"] for r in src.read_table("scene")}
    samples = src.read_table("sample")
    tokens = [s["token"] for s in samples if scene_token.get(s["scene_token"]) in selected]
    wanted = set(tokens)
    ts = {s["token"]: int(s["timestamp"]) for s in samples}
    ann = src.read_table("sample_annotation")
    by_token = {a["token"]: a for a in ann}
    instances = {r["token"]: r for r in src.read_table("instance")}
    categories = {r["token"]: r["name"] for r in src.read_table("category")}
    attributes = {r["token"]: r["name"] for r in src.read_table("attribute")}
    rows: dict[str, list[dict]] = {t: [] for t in tokens}
    racks: dict[str, list[dict]] = {t: [] for t in tokens}
    count = 0
    for a in ann:
        if a["sample_token"] not in wanted:
            continue
        count += 1
        inst = instances.get(a["instance_token"])
        category = categories.get(inst["category_token"], "") if inst else ""
        if category == BIKE_RACK:
            racks[a["sample_token"]].append(a)
        name = DETECTION_MAPPING.get(category)
        if name is None or name not in cfg.class_range:
            continue
        if int(a.get("num_lidar_pts", 0)) + int(a.get("num_radar_pts", 0)) == 0:
            continue
        attr = [attributes.get(t, "") for t in a.get("attribute_tokens", [])]
        if len(attr) > 1:
            raise MetricsError(f"annotation {a['token']} has {len(attr)} attributes; at most one is allowed")
        vel = box_velocity(a, by_token, ts)
        rows[a["sample_token"]].append(
            {
                "translation": a["translation"],
                "size": a["size"],
                "rotation": a["rotation"],
                "velocity": vel,
                "detection_name": name,
                "attribute_name": attr[0] if attr else "",
                "num_radar_pts": int(a.get("num_radar_pts", 0)),
            }
        )
    if count == 0:
        raise MetricsError(f"{dataroot}/{version}: no annotations for the {len(tokens)} evaluated samples")
    ego = _ego_positions(src, wanted)
    gt = GroundTruth(tokens, {}, ego, racks, count)
    for t in tokens:
        gt.boxes[t] = _filter(Boxes.from_rows(rows[t]), gt, t, cfg)
    return gt


def _ego_positions(src, wanted: set[str]) -> dict[str, np.ndarray]:
    """x/y of each sample's LIDAR_TOP keyframe ego pose (the devkit's reference for the class range);
    a recording without LIDAR_TOP uses the sample's first keyframe record."""
    channel = {
        c["token"]: s_["channel"]
        for c in src.read_table("calibrated_sensor")
        for s_ in [next(x for x in src.read_table("sensor") if x["token"] == c["sensor_token"])]
    }
    poses = {p["token"]: p["translation"] for p in src.read_table("ego_pose")}
    out: dict[str, np.ndarray] = {}
    for sd in src.read_table("sample_data"):
        t = sd["sample_token"]
        if t not in wanted or not sd.get("is_key_frame"):
            continue
        lidar = channel.get(sd["calibrated_sensor_token"]) == "LIDAR_TOP"
        if lidar or t not in out:
            out[t] = np.asarray(poses[sd["ego_pose_token"]][:2], np.float64)
    missing = wanted - set(out)
    if missing:
        raise MetricsError(f"{len(missing)} samples have no keyframe sample_data (no ego pose)")
    return out


def box_velocity(ann: dict, by_token: dict[str, dict], timestamps: dict[str, int]) -> list[float]:
    """Global (vx, vy) of an annotation as nuscenes-devkit's NuScenes.box_velocity computes it."""
    has_prev, has_next = bool(ann.get("prev")), bool(ann.get("next"))
    if not has_prev and not has_next:
        return [np.nan, np.nan]
    first = by_token[ann["prev"]] if has_prev else ann
    last = by_token[ann["next"]] if has_next else ann
    dt = 1e-6 * timestamps[last["sample_token"]] - 1e-6 * timestamps[first["sample_token"]]
    if dt > MAX_VELOCITY_GAP_S * (2 if has_prev and has_next else 1):
        return [np.nan, np.nan]
    diff = np.asarray(last["translation"], np.float64) - np.asarray(first["translation"], np.float64)
    return list(diff[:2] / dt)


def _filter(boxes: Boxes, gt: GroundTruth, token: str, cfg: DetectionConfig) -> Boxes:
    """The devkit's filter_eval_boxes: class range, then bicycles/motorcycles inside a bicycle rack."""
    if not len(boxes):
        return boxes
    dist = np.hypot(*(boxes.translation[:, :2] - gt.ego_xy[token]).T)
    limit = np.asarray([cfg.class_range[n] for n in boxes.names], np.float64)
    keep = dist < limit
    for i in np.flatnonzero(keep):
        if boxes.names[i] in ("bicycle", "motorcycle") and any(
            _in_box(boxes.translation[i], r) for r in gt.bike_racks.get(token, [])
        ):
            keep[i] = False
    return boxes.take(keep)


# --- predictions --------------------------------------------------------------------------------
def load_predictions(results, gt: GroundTruth, config: DetectionConfig | None = None) -> dict[str, Boxes]:
    """The submission's boxes of the evaluated samples, checked and range-filtered. results: a path
    to a submission JSON, its dict, or {sample_token: [box, ...]}."""
    cfg = config or DetectionConfig()
    if isinstance(results, str | os.PathLike):
        with open(results, encoding="utf-8") as f:
            results = json.load(f)
    if "results" in results and isinstance(results["results"], dict):
        results = results["results"]
    missing = [t for t in gt.sample_tokens if t not in results]
    if missing:
        raise MetricsError(
            f"the results lack {len(missing)} of the {len(gt.sample_tokens)} evaluated samples"
        )
    out = {}
    for t in gt.sample_tokens:
        rows = results[t]
        if len(rows) > cfg.max_boxes_per_sample:
            raise MetricsError(f"sample {t}: {len(rows)} boxes, at most {cfg.max_boxes_per_sample} allowed")
        bad = {r["detection_name"] for r in rows} - set(cfg.class_range)
        if bad:
            raise MetricsError(f"sample {t}: unknown detection_name {sorted(bad)}")
        if any(not np.isfinite(r["detection_score"]) for r in rows):
            raise MetricsError(f"sample {t}: a detection_score is not finite")
        out[t] = _filter(Boxes.from_rows(rows), gt, t, cfg)
    return out


# --- the metric ---------------------------------------------------------------------------------
def accumulate(gt: GroundTruth, pred: dict[str, Boxes], name: str, dist_th: float) -> dict | None:
    """Precision, confidence and TP error curves at the 101 recall points for one class and
    threshold; None when the class has no GT or no match (the devkit's no_predictions)."""
    return curves(match_class(gt, pred, name, dist_th))


def match_class(gt: GroundTruth, pred: dict[str, Boxes], name: str, dist_th: float) -> ClassMatches | None:
    """The devkit's greedy matching of one class (each prediction, by descending score, to the nearest
    unmatched GT of its sample within dist_th); None when the class has no GT."""
    tokens = gt.sample_tokens
    gts = {t: gt.boxes[t].take(gt.boxes[t].names == name) for t in tokens}
    npos = np.array([len(gts[t]) for t in tokens], dtype=np.int64)
    if npos.sum() == 0:
        return None
    preds = [(t, pred[t].take(pred[t].names == name)) for t in tokens]
    sample = np.concatenate([np.full(len(b), k) for k, (_, b) in enumerate(preds)] + [np.zeros(0, int)])
    row = np.concatenate([np.arange(len(b)) for _, b in preds] + [np.zeros(0, int)])
    scores = np.concatenate([b.scores for _, b in preds] + [np.zeros(0)])
    # descending score; ties: the later box first (the devkit sorts (score, index) and reverses)
    order = np.lexsort((np.arange(len(scores)), scores))[::-1]
    taken = {t: np.zeros(len(b), bool) for t, b in gts.items()}
    tp = np.zeros(len(order))
    errs = {m: [] for m in TP_METRICS}
    period = np.pi if name == "barrier" else 2 * np.pi
    for k, i in enumerate(order):
        t, p = preds[sample[i]][0], preds[sample[i]][1]
        j, g = row[i], gts[t]
        if not len(g):
            continue
        d = np.linalg.norm(g.translation[:, :2] - p.translation[j, :2], axis=1)
        d[taken[t]] = np.inf
        best = int(np.argmin(d))
        if not d[best] < dist_th:
            continue
        taken[t][best] = True
        tp[k] = 1
        errs["trans_err"].append(d[best])
        errs["vel_err"].append(np.linalg.norm(p.velocity[j] - g.velocity[best]))
        errs["scale_err"].append(1 - scale_iou(g.size[best], p.size[j]))
        errs["orient_err"].append(float(angle_diff(g.yaw[best], p.yaw[j], period)))
        a = g.attributes[best]
        errs["attr_err"].append(np.nan if a == "" else 1.0 - float(a == p.attributes[j]))
    errs_arr = {m: np.asarray(v, np.float64) for m, v in errs.items()}
    return ClassMatches(sample[order], scores[order], tp, errs_arr, npos)


def _no_tp(name: str, metric: str) -> bool:
    """The devkit's exclusions: no orientation/velocity/attribute for cones, none of the latter two
    for barriers."""
    return (name == "traffic_cone" and metric in ("attr_err", "vel_err", "orient_err")) or (
        name == "barrier" and metric in ("attr_err", "vel_err")
    )


def _summarise(curve, cfg: DetectionConfig):
    """(label_aps, class_tp, class_ap, mean_ap, tp_errors, tp_scores, nds) from `curve(name, th)`, the
    accumulate curves of a class at a threshold."""
    label_aps, class_tp = {}, {}
    for name in cfg.class_names:
        curves_ = {th: curve(name, th) for th in cfg.dist_ths}
        label_aps[name] = {th: calc_ap(md, cfg.min_recall, cfg.min_precision) for th, md in curves_.items()}
        md = curves_.get(cfg.dist_th_tp)
        if md is None and cfg.dist_th_tp not in curves_:
            md = curve(name, cfg.dist_th_tp)
        class_tp[name] = {
            m: np.nan if _no_tp(name, m) else calc_tp(md, cfg.min_recall, m) for m in TP_METRICS
        }
    class_ap = {n: float(np.mean(list(v.values()))) for n, v in label_aps.items()}
    mean_ap = float(np.mean(list(class_ap.values())))
    tp_errors = {}
    for m in TP_METRICS:
        vals = np.asarray([class_tp[n][m] for n in cfg.class_names], np.float64)
        tp_errors[m] = float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan")
    # 1 - error bounded below by 0; a NaN error scores 0 (the devkit's max(0.0, nan))
    tp_scores = {m: max(0.0, 1.0 - e) if np.isfinite(e) else 0.0 for m, e in tp_errors.items()}
    nds = (cfg.mean_ap_weight * mean_ap + sum(tp_scores.values())) / (cfg.mean_ap_weight + len(tp_scores))
    return label_aps, class_tp, class_ap, mean_ap, tp_errors, tp_scores, float(nds)


def class_matches(results, gt: GroundTruth, config: DetectionConfig | None = None) -> dict:
    """{(class, threshold): ClassMatches | None} of a submission: the matching evaluate does, kept so
    that resamples of the samples (`resampled_nds`) need not match again."""
    cfg = config or DetectionConfig()
    pred = load_predictions(results, gt, cfg)
    ths = sorted({*cfg.dist_ths, cfg.dist_th_tp})
    return {(n, th): match_class(gt, pred, n, th) for n in cfg.class_names for th in ths}


def resampled_nds(matches: dict, weights: np.ndarray, config: DetectionConfig | None = None) -> float:
    """NDS of `class_matches` with sample k counted weights[k] times (integer weights)."""
    cfg = config or DetectionConfig()
    return _summarise(lambda name, th: curves(matches[(name, th)], weights), cfg)[-1]


def evaluate(results, gt: GroundTruth, config: DetectionConfig | None = None) -> DetectionMetrics:
    """mAP, NDS and the rest for a submission (path, dict or {token: boxes}) against `gt`."""
    cfg = config or DetectionConfig()
    pred = load_predictions(results, gt, cfg)
    label_aps, class_tp, class_ap, mean_ap, tp_errors, tp_scores, nds = _summarise(
        lambda name, th: accumulate(gt, pred, name, th), cfg
    )
    return DetectionMetrics(
        nds=float(nds),
        mean_ap=mean_ap,
        class_ap=class_ap,
        label_aps=label_aps,
        class_tp=class_tp,
        tp_errors=tp_errors,
        tp_scores=tp_scores,
        num_gt=sum(len(b) for b in gt.boxes.values()),
        num_pred=sum(len(b) for b in pred.values()),
        samples=len(gt.sample_tokens),
    )


def evaluate_recording(
    results, dataroot: str | os.PathLike, version: str, split: str | None = None, scenes=None
) -> DetectionMetrics:
    """load_ground_truth + evaluate in one call."""
    return evaluate(results, load_ground_truth(dataroot, version, split, scenes))
