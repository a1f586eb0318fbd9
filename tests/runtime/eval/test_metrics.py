"""sparc.runtime.eval.metrics against nuscenes-devkit's DetectionEval on the same results files, and on a
hand-made case whose answer is known."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sparc.runtime.eval import metrics as M

VERSION, SPLIT = "v1.0-mini", "synthetic_val"


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    from sparc.synth import make_recording

    root = tmp_path_factory.mktemp("metrics-rec")
    make_recording(root, scenes=2, frames=4, seed=3)
    return str(root)


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _gt_rows(root: str) -> dict[str, list[dict]]:
    """Every annotation of the split as a submission box (score 1), before any filtering."""
    from sparc.runtime.io.nuscenes import NuScenesSource

    src = NuScenesSource(root, VERSION, split=SPLIT, cameras=(), radars=())
    cats = {r["token"]: r["name"] for r in src.read_table("category")}
    inst = {r["token"]: cats[r["category_token"]] for r in src.read_table("instance")}
    attrs = {r["token"]: r["name"] for r in src.read_table("attribute")}
    out = {s["token"]: [] for s in src.read_table("sample")}
    for a in src.read_table("sample_annotation"):
        name = M.DETECTION_MAPPING.get(inst[a["instance_token"]])
        if name is None:
            continue
        out[a["sample_token"]].append(
            {
                "sample_token": a["sample_token"],
                "translation": list(a["translation"]),
                "size": list(a["size"]),
                "rotation": list(a["rotation"]),
                "velocity": [0.0, 0.0],
                "detection_name": name,
                "detection_score": 1.0,
                "attribute_name": attrs[a["attribute_tokens"][0]] if a["attribute_tokens"] else "",
            }
        )
    return out


def _perturb(rows: dict[str, list[dict]], seed: int, noise: float, drop: float, fp: int, wrong: float):
    rng = np.random.default_rng(seed)
    names = list(M.DetectionConfig().class_range)
    out = {}
    for token, boxes in rows.items():
        mine = []
        for b in boxes:
            if rng.random() < drop:
                continue
            b = json.loads(json.dumps(b))
            b["translation"] = [v + noise * rng.normal() for v in b["translation"]]
            b["size"] = [max(0.1, v * (1 + 0.3 * noise * rng.normal())) for v in b["size"]]
            yaw = M.quaternion_yaw(b["rotation"]) + noise * rng.normal()
            b["rotation"] = _yaw_quat(yaw)
            b["velocity"] = [float(v) for v in 3 * noise * rng.normal(size=2)]
            b["detection_score"] = float(rng.uniform(0.05, 1.0))
            if rng.random() < wrong:
                b["detection_name"] = names[rng.integers(len(names))]
            if rng.random() < 0.2:
                b["attribute_name"] = ""
            mine.append(b)
        centre = np.mean([b["translation"] for b in boxes], axis=0) if boxes else np.zeros(3)
        for _ in range(fp):
            mine.append(
                {
                    "sample_token": token,
                    "translation": [float(v) for v in centre + rng.uniform(-45, 45, 3) * [1, 1, 0]],
                    "size": [float(v) for v in rng.uniform(0.5, 5, 3)],
                    "rotation": _yaw_quat(float(rng.uniform(-3, 3))),
                    "velocity": [float(v) for v in rng.normal(size=2)],
                    "detection_name": names[rng.integers(len(names))],
                    "detection_score": float(rng.choice([0.3, 0.5, rng.uniform()])),  # ties included
                    "attribute_name": "",
                }
            )
        out[token] = mine
    return out


def _devkit(root: str, path: str, out_dir: str) -> dict:
    pytest.importorskip("nuscenes")
    from nuscenes import NuScenes
    from nuscenes.eval.detection.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval

    nusc = NuScenes(version=VERSION, dataroot=root, verbose=False)
    ev = DetectionEval(
        nusc, config_factory("detection_cvpr_2019"), path, eval_set=SPLIT, output_dir=out_dir, verbose=False
    )
    metrics, _ = ev.evaluate()
    return metrics.serialize()


CASES = {
    "exact": dict(noise=0.0, drop=0.0, fp=0, wrong=0.0),
    "noisy": dict(noise=0.4, drop=0.2, fp=5, wrong=0.1),
    "bad": dict(noise=1.5, drop=0.5, fp=30, wrong=0.4),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_equals_devkit_detection_eval(rec, tmp_path, case):
    results = _perturb(_gt_rows(rec), seed=len(case), **CASES[case])
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"meta": {"use_camera": True}, "results": results}))
    ref = _devkit(rec, str(path), str(tmp_path))
    mine = M.evaluate_recording(str(path), rec, VERSION, split=SPLIT)
    assert mine.nds == pytest.approx(ref["nd_score"], abs=1e-6)
    assert mine.mean_ap == pytest.approx(ref["mean_ap"], abs=1e-6)
    for name, ap in ref["mean_dist_aps"].items():
        assert mine.class_ap[name] == pytest.approx(ap, abs=1e-6), name
    for name, per_th in ref["label_aps"].items():
        for th, ap in per_th.items():
            assert mine.label_aps[name][float(th)] == pytest.approx(ap, abs=1e-6), (name, th)
    for m, err in ref["tp_errors"].items():
        assert mine.tp_errors[m] == pytest.approx(err, abs=1e-6, nan_ok=True), m
    for name, errs in ref["label_tp_errors"].items():
        for m, err in errs.items():
            assert mine.class_tp[name][m] == pytest.approx(err, abs=1e-6, nan_ok=True), (name, m)
    if case == "exact":
        assert mine.mean_ap > 0.5 and mine.nds > 0.5  # every class present in GT scores AP 1


# --- a hand-made case ----------------------------------------------------------------------------
def _hand_gt(boxes: list[dict]) -> M.GroundTruth:
    rows = [{"velocity": [0.0, 0.0], "rotation": [1, 0, 0, 0], "attribute_name": "", **b} for b in boxes]
    return M.GroundTruth(["s"], {"s": M.Boxes.from_rows(rows)}, {"s": np.zeros(2)}, {"s": []}, len(rows))


def _box(x: float, y: float, score: float, name: str = "car", **kw) -> dict:
    return {
        "translation": [x, y, 0.0],
        "size": [2.0, 4.0, 1.5],
        "rotation": [1, 0, 0, 0],
        "velocity": [0.0, 0.0],
        "detection_name": name,
        "detection_score": score,
        "attribute_name": "",
        **kw,
    }


def test_hand_made_case():
    gt = _hand_gt([_box(10, 0, 0), _box(20, 0, 0)])
    # one exact hit (score 0.9), one false positive (0.8) -> recall 0.5 at precision 1, then 0.5
    res = {"s": [_box(10, 0, 0.9), _box(30, 5, 0.8)]}
    m = M.evaluate(res, gt)
    # interpolated precision: 1 at recall points 0.11..0.49 (39 of the 90 above 0.1), 0.5 at recall
    # 0.5 (the false positive's, same recall), 0 beyond; AP = mean((p - 0.1)+) / 0.9
    ap = (39 * 0.9 + 0.4) / 90 / 0.9
    assert m.class_ap["car"] == pytest.approx(ap)
    assert m.class_ap["truck"] == 0.0  # no GT of the class: AP 0, errors 1
    assert m.class_tp["car"]["trans_err"] == pytest.approx(0.0)
    assert m.class_tp["truck"]["trans_err"] == 1.0
    assert math.isnan(m.class_tp["traffic_cone"]["orient_err"])
    # mAP: car only; TP errors: car 0, the 9 others 1 (cones and barriers partly NaN, left out)
    assert m.mean_ap == pytest.approx(ap / 10)
    tp = {"trans_err": 0.9, "scale_err": 0.9, "orient_err": 8 / 9, "vel_err": 7 / 8, "attr_err": 7 / 8}
    for k, v in tp.items():
        assert m.tp_errors[k] == pytest.approx(v)
    want = (5 * m.mean_ap + sum(1 - v for v in tp.values())) / 10
    assert m.nds == pytest.approx(want)


def _two_samples() -> tuple[M.GroundTruth, dict]:
    rows = {
        "a": [_box(10, 0, 0), _box(20, 0, 0, name="truck")],
        "b": [_box(5, 5, 0), _box(-8, 3, 0)],
    }
    gt = M.GroundTruth(
        ["a", "b"],
        {t: M.Boxes.from_rows([{"velocity": [0.0, 0.0], **r} for r in v]) for t, v in rows.items()},
        {t: np.zeros(2) for t in rows},
        {t: [] for t in rows},
        4,
    )
    res = {
        "a": [_box(10.3, 0, 0.9), _box(30, 5, 0.8), _box(20, 0.4, 0.6, name="truck")],
        "b": [_box(5, 5.2, 0.7), _box(-8, 4.5, 0.5), _box(1, 1, 0.95)],
    }
    return gt, res


def test_resampled_nds_with_unit_weights_is_evaluate():
    gt, res = _two_samples()
    assert M.resampled_nds(M.class_matches(res, gt), np.ones(2, int)) == pytest.approx(
        M.evaluate(res, gt).nds
    )


def test_resampled_nds_counts_a_sample_as_repeated():
    gt, res = _two_samples()
    tokens = ["a#0", "b#0", "b#1", "b#2"]  # weights (1, 3)
    src = {t: t.split("#")[0] for t in tokens}
    repeated = M.GroundTruth(
        tokens,
        {t: gt.boxes[src[t]] for t in tokens},
        {t: np.zeros(2) for t in tokens},
        {t: [] for t in tokens},
        8,
    )
    want = M.evaluate({t: res[src[t]] for t in tokens}, repeated).nds
    assert M.resampled_nds(M.class_matches(res, gt), np.array([1, 3])) == pytest.approx(want)


def test_hand_made_errors_and_range():
    # a 1 m offset, a 2x size, a 90 degree yaw and 1 m/s velocity error; a box beyond the car range
    gt = _hand_gt([_box(10, 0, 0), _box(60, 0, 0)])
    assert len(gt.boxes["s"]) == 2  # hand-made GT is not range-filtered; predictions are
    pred = _box(
        11, 0, 0.7, size=[2.0, 8.0, 1.5], rotation=[math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]
    )
    pred["velocity"] = [0.0, 1.0]
    m = M.evaluate({"s": [pred, _box(60, 0, 0.9)]}, gt)  # the 60 m box is dropped before matching
    assert m.num_pred == 1
    tp = m.class_tp["car"]
    assert tp["trans_err"] == pytest.approx(1.0)
    assert tp["scale_err"] == pytest.approx(0.5)
    assert tp["orient_err"] == pytest.approx(math.pi / 2)
    assert tp["vel_err"] == pytest.approx(1.0)
    # AP: the 1 m offset misses at 0.5 m and at 1 m (a match needs distance < threshold)
    assert m.label_aps["car"][0.5] == 0.0 and m.label_aps["car"][1.0] == 0.0
    assert m.label_aps["car"][2.0] == pytest.approx(40 * 0.9 / 90 / 0.9)  # precision 1 up to recall 0.5


def test_bad_results_are_refused():
    gt = _hand_gt([_box(10, 0, 0)])
    with pytest.raises(M.MetricsError, match="lack"):
        M.evaluate({}, gt)
    with pytest.raises(M.MetricsError, match="at most 500"):
        M.evaluate({"s": [_box(1, 0, 0.5)] * 501}, gt)
    with pytest.raises(M.MetricsError, match="unknown detection_name"):
        M.evaluate({"s": [_box(1, 0, 0.5, name="tree")]}, gt)


def test_runtime_module_is_torch_free():
    import subprocess
    import sys

    code = "import sys; import sparc.runtime.eval.metrics; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
