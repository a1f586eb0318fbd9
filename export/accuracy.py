"""Accuracy as an export gate: NDS/mAP of every exported precision next to torch FP32 on a labelled split.

When `sparc-export --validate-data` points at a recording with annotations, the export (its graphs and
a provisional manifest in the temporary folder) runs through the runtime's `Detector` over the frames
of the accuracy split (`--accuracy-split`, default: the recording's val split, else every scene;
`--accuracy-frames` caps them, taken in time order): once with the checkpoint's torch stage modules
(backend "torch", FP32: the reference) and once per exported precision on ONNX Runtime (and OpenVINO
f32, bf16 where this CPU has native bf16, and int8 when exported, with `--backends openvino`). Each
run's `Detections.to_nuscenes()` rows are scored with the torch-free `sparc.runtime.eval.metrics` (equal to nuscenes-devkit's
DetectionEval, tests/runtime/eval/test_metrics.py) on the same samples.

The gate (`NDS_TOLERANCE`): |NDS - NDS(torch fp32)| within 0.01 for fp32 and fp16, 0.02 for bf16 and
whole-graph int8, 0.01 for int8 when only the camera backbone holds INT8 nodes (the pipeline passes
INT8_CAMERA_TOLERANCE then). A reduced precision (fp16, bf16, int8) also needs BOX_MATCH (>= 95% of
torch's boxes scoring above 0.3 matched by a same-class box within 0.5 m), judged on a second pass whose
every frame runs on the torch run's memory before it (`forced_run`): the same inputs frame by frame, so
what it measures is the precision and not how far two memories drift apart in a scene. The verdict's standard
is `--accuracy-frames` held-out frames (at least GATE_FRAMES, 100): on a shorter split the gate still
runs, on the frames there are, and every reduced-precision row, the verdict line and the manifest's
accuracy section say on how many frames it was judged and that it is below the standard
(`limited`): such a pass is a limited one, never reported as the standard's. Every row prints a 95%
interval on dNDS: a paired bootstrap over frames (`dnds_interval`), reported, not gating. A row
outside fails its precision; OpenVINO rows are reported, not gating (as its tensor validation: the
runtime then runs those graphs elsewhere). A recording without annotations skips the step with a
one-line note.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sparc.export.tolerance import BOX_MATCH

NDS_TOLERANCE = {"fp32": 0.01, "fp16": 0.01, "bf16": 0.02, "int8": 0.02}
INT8_CAMERA_TOLERANCE = 0.01  # int8 when only the camera backbone holds INT8 nodes (whole graph: 0.02)
REFERENCE = ("torch", "fp32")
GATE_FRAMES = 100  # held-out frames the verdict's standard asks for (the --accuracy-frames default)
# dNDS interval: a paired bootstrap over frames (the same resample for both runs). Frames, not scenes:
# a 5-scene recording gives a scene bootstrap 5 units, too few for a 95% interval; consecutive frames
# of a scene are correlated (memory carried), so the frame interval is the narrower of the two.
BOOTSTRAP_RESAMPLES = 200
BOOTSTRAP_SEED = 0


@dataclass
class AccuracyReport:
    """Rows per (backend, precision): the reference first; `skipped` holds the note when not measured."""

    rows: list[dict] = field(default_factory=list)
    split: str = ""
    frames: int = 0
    samples: int = 0
    gt_boxes: int = 0
    skipped: str = ""
    seconds: float = 0.0
    min_frames: int = 0  # frames the verdict's standard asks for (the gate's --accuracy-frames)

    @property
    def passed(self) -> bool:
        return all(r["passed"] for r in self.rows if r["gating"])

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.rows if r["gating"] and not r["passed"]]

    @property
    def limited(self) -> str:
        """Why the verdict is below the standard ("" when it is not): fewer frames than asked for."""
        if self.frames >= self.min_frames:
            return ""
        return f"judged on {self.frames} frames, below the {self.min_frames} of the gate's standard"

    def to_dict(self) -> dict:
        if self.skipped:
            return {"skipped": self.skipped}
        return {
            "passed": self.passed,
            "split": self.split,
            "frames": self.frames,
            "samples": self.samples,
            "gt_boxes": self.gt_boxes,
            "scorer": "sparc.runtime.eval.metrics (nuScenes detection_cvpr_2019, equal to DetectionEval)",
            "min_frames": self.min_frames,
            "limited": self.limited,
            "tolerance_nds": NDS_TOLERANCE,
            "box_match": BOX_MATCH,
            "dNDS_interval": f"paired bootstrap over frames, {BOOTSTRAP_RESAMPLES} resamples, 95%",
            "seconds": round(self.seconds, 1),
            "rows": self.rows,
        }


def default_split(dataroot, version: str) -> str | None:
    """The recording's val split: "val" in splits.json, else a split whose name ends in "val"; None
    (every scene) when there is none."""
    import json
    from pathlib import Path

    path = Path(dataroot) / version / "splits.json"
    splits = json.loads(path.read_text()) if path.exists() else {}
    if "val" in splits:
        return "val"
    return next((s for s in sorted(splits) if s.endswith("val")), None)


def judge(
    metrics: dict[tuple[str, str], dict],
    seconds: dict | None = None,
    frames: int | None = None,
    min_frames: int = 0,
    tolerances: dict[str, float] | None = None,
) -> list[dict]:
    """Rows from {(backend, precision): metrics dict (sparc.runtime.eval.metrics to_dict(), with the
    "dNDS_ci" and "box_match" measure adds)}: dNDS against the torch FP32 entry and the verdict. A
    reduced precision passes within its NDS tolerance (`tolerances` over NDS_TOLERANCE) when at least
    BOX_MATCH["matched"] of torch's boxes above its score are matched; judged on `frames` <
    `min_frames`, its row's "limited" says so (the verdict stands, as a limited one)."""
    tol_of = {**NDS_TOLERANCE, **(tolerances or {})}
    ref = metrics[REFERENCE]
    rows = []
    for (backend, prec), m in metrics.items():
        is_ref = (backend, prec) == REFERENCE
        tol = None if is_ref else tol_of.get(prec, 0.02)
        d = m["NDS"] - ref["NDS"]
        why = [] if tol is None or abs(d) <= tol + 1e-12 else [f"dNDS {d:+.4f} beyond {tol:g}"]
        reduced = not is_ref and prec != "fp32"
        if reduced:
            why += _box_failures(m.get("box_match"))
        short = reduced and frames is not None and frames < min_frames
        rows.append(
            {
                "backend": backend,
                "precision": prec,
                "NDS": m["NDS"],
                "mAP": m["mAP"],
                "dNDS": 0.0 if is_ref else d,
                "dNDS_ci95": None if is_ref else m.get("dNDS_ci"),
                "box_match": None if is_ref else m.get("box_match"),
                "dmAP": 0.0 if is_ref else m["mAP"] - ref["mAP"],
                "tolerance": tol,
                "passed": not why,
                "why": "; ".join(why),
                "limited": f"judged on {frames} frames, below the {min_frames} of the standard"
                if short
                else "",
                "gating": not is_ref and backend == "ort",
                "per_class_AP": m["per_class_AP"],
                "tp_errors": m["tp_errors"],
                "pred_boxes": m.get("pred_boxes"),
                "seconds": (seconds or {}).get((backend, prec)),
            }
        )
    return rows


def _box_failures(box: dict | None) -> list[str]:
    """What keeps a reduced precision within its NDS tolerance from passing: too few of torch's boxes
    matched."""
    out = []
    need = BOX_MATCH["matched"]
    if box is not None and box["matched"] < need:
        out.append(
            f"{box['matched']:.1%} of {box['boxes']} torch boxes scoring >{BOX_MATCH['min_score']:g} matched "
            f"(min {need:.0%}, same class within {BOX_MATCH['radius_m']:g} m)"
        )
    return out


def box_match(ref: dict[str, list[dict]], test: dict[str, list[dict]]) -> dict:
    """{"matched", "boxes"}: of `ref`'s boxes scoring above BOX_MATCH["min_score"] (nuScenes rows per
    sample), the fraction a same-class box of `test` matches with its centre within BOX_MATCH's radius
    (greedy, by descending score, each test box used once)."""
    total = hit = 0
    for token, rows in ref.items():
        cand = test.get(token, [])
        used = np.zeros(len(cand), dtype=bool)
        centres = np.array([c["translation"] for c in cand], np.float64).reshape(-1, 3)  # (M, 3)
        names = np.array([c["detection_name"] for c in cand])
        for r in sorted(rows, key=lambda r: -r["detection_score"]):
            if r["detection_score"] <= BOX_MATCH["min_score"]:
                continue
            total += 1
            ok = np.flatnonzero((names == r["detection_name"]) & ~used)
            if not len(ok):
                continue
            d = np.linalg.norm(centres[ok] - np.asarray(r["translation"]), axis=1)
            if d.min() <= BOX_MATCH["radius_m"]:
                used[ok[int(np.argmin(d))]] = True
                hit += 1
    return {"matched": hit / total if total else 1.0, "boxes": total}


def dnds_interval(ref_matches: dict, test_matches: dict, samples: int) -> list[float]:
    """[low, high] 95% paired bootstrap interval of NDS(test) - NDS(ref) over resampled frames."""
    from sparc.runtime.eval.metrics import resampled_nds

    rng = np.random.default_rng(BOOTSTRAP_SEED)
    deltas = []
    for _ in range(BOOTSTRAP_RESAMPLES):
        w = rng.multinomial(samples, np.full(samples, 1.0 / samples))  # (samples,) copies of each
        deltas.append(resampled_nds(test_matches, w) - resampled_nds(ref_matches, w))
    return [float(np.percentile(deltas, 2.5)), float(np.percentile(deltas, 97.5))]


def measure(export_dir, checkpoint: str, dataroot, version: str, split: str | None, max_frames, runs, log):
    """{(backend, precision): metrics dict}, seconds per run, and the split facts: each run a fresh
    Detector (sequential schedule, its own memory) over the same frames. A box-matched run (`box_matched`)
    runs the frames a second time, each on the torch run's memory before it (`forced_run`): its boxes are
    matched against torch's frame by frame on the same inputs. Run free, two correct implementations part
    within a scene (a near tie in the memory's top-k goes the other way and a remembered object is another
    query from then on): ORT FP32 against torch on the 5-scene demo recording matches every box on a
    scene's first 5 frames and 73% on its 20th."""
    from sparc.runtime.eval.metrics import GroundTruth, class_matches, evaluate, load_ground_truth

    gt = load_ground_truth(dataroot, version, split=split)
    results, seconds, forced = {}, {}, {}
    memory: dict[str, object] = {}  # sample token -> the torch run's MemorySnapshot before that frame
    for backend, prec in runs:
        start = time.perf_counter()
        keep = memory if (backend, prec) == REFERENCE else None
        results[(backend, prec)] = free_run(
            export_dir, backend, prec, checkpoint, dataroot, version, split, max_frames, keep
        )
        if box_matched(backend, prec):
            forced[(backend, prec)] = forced_run(
                export_dir, backend, prec, checkpoint, dataroot, version, split, memory
            )
        seconds[(backend, prec)] = round(time.perf_counter() - start, 1)
        log(
            f"      accuracy: {backend} {prec}: {len(results[(backend, prec)])} frames"
            f"{' (twice: free, then on torch memory)' if (backend, prec) in forced else ''}"
            f" in {seconds[(backend, prec)]:.1f} s"
        )
    tokens = list(results[REFERENCE])
    keep = set(tokens)
    sub = GroundTruth(
        [t for t in gt.sample_tokens if t in keep],
        {t: b for t, b in gt.boxes.items() if t in keep},
        gt.ego_xy,
        gt.bike_racks,
        gt.num_annotations,
    )
    metrics = {k: evaluate(v, sub).to_dict() for k, v in results.items()}
    ref = class_matches(results[REFERENCE], sub)
    for k, v in results.items():
        if k != REFERENCE:  # the interval against torch fp32 on the same frames
            metrics[k]["dNDS_ci"] = dnds_interval(ref, class_matches(v, sub), len(sub.sample_tokens))
        if k in forced:
            metrics[k]["box_match"] = box_match(results[REFERENCE], forced[k])
    facts = {
        "split": split or "all scenes",
        "frames": len(tokens),
        "samples": len(sub.sample_tokens),
        "gt_boxes": sum(len(b) for b in sub.boxes.values()),
    }
    return metrics, seconds, facts


def box_matched(backend: str, precision: str) -> bool:
    """Whether a run's boxes are matched against torch's (BOX_MATCH): the gating reduced precisions."""
    return backend == "ort" and precision != "fp32"


def _detector(export_dir, backend: str, precision: str, checkpoint: str):
    from sparc.runtime import Detector

    return Detector.from_export(
        export_dir,
        backend=backend,
        precision=precision,
        schedule="sequential",
        threads="2",
        checkpoint=checkpoint,
        buckets_ahead=False,  # only the buckets the frames use: the export's peak memory is here
    )


def free_run(
    export_dir,
    backend,
    precision,
    checkpoint,
    dataroot,
    version,
    split,
    max_frames,
    memory: dict | None = None,
) -> dict[str, list[dict]]:
    """{sample token: nuScenes rows} of one Detector over the first `max_frames` frames, its memory
    carried; `memory`, when given, gets each frame's MemorySnapshot from before it."""
    from sparc.runtime import open_recording

    rows = {}
    with _detector(export_dir, backend, precision, checkpoint) as det:
        frames = open_recording(dataroot, version, config=det, split=split)
        for frame in itertools.islice(frames, max_frames):
            if memory is not None:
                memory[frame.sample_token] = det.memory_snapshot()
            d = det.step(frame)
            rows[d.sample_token] = d.to_nuscenes()
    return rows


def forced_run(
    export_dir, backend, precision, checkpoint, dataroot, version, split, memory: dict
) -> dict[str, list[dict]]:
    """{sample token: nuScenes rows} of one Detector over the frames of `memory`, each frame run on
    the memory snapshot taken before it (the reference run's), not on its own."""
    from sparc.runtime import open_recording

    rows = {}
    with _detector(export_dir, backend, precision, checkpoint) as det:
        frames = open_recording(dataroot, version, config=det, split=split)
        for frame in itertools.islice(frames, len(memory)):
            det.restore_memory(memory[frame.sample_token])
            d = det.step(frame)
            rows[d.sample_token] = d.to_nuscenes()
    return rows


def run_accuracy(
    export_dir,
    checkpoint: str,
    dataroot,
    version: str,
    precisions,
    backends=("ort",),
    split: str | None = None,
    max_frames: int | None = None,
    log: Callable[[str], None] = print,
    measure_fn=measure,
    tolerances: dict[str, float] | None = None,
) -> AccuracyReport:
    """The accuracy step (module docstring) on the first `max_frames` frames of the split (the
    verdict's standard: on fewer, it is a limited one); `tolerances` overrides NDS_TOLERANCE per
    precision. measure_fn: injectable for tests."""
    from sparc.runtime.eval.metrics import MetricsError, load_ground_truth

    split = split if split is not None else default_split(dataroot, version)
    try:
        load_ground_truth(dataroot, version, split=split)
    except MetricsError as e:
        return AccuracyReport(skipped=f"accuracy: skipped, {dataroot} has no annotations to score ({e})")
    from sparc.export.openvino import bf16_unchecked
    from sparc.runtime.engine.backends import BACKEND_PRECISIONS

    runs = [REFERENCE] + [("ort", p) for p in precisions if p in BACKEND_PRECISIONS["ort"]]
    for p in precisions:
        if p not in BACKEND_PRECISIONS["ort"]:
            log(f"accuracy: {p} is not run by the runtime's ort backend yet; not measured")
    if "openvino" in backends and "fp32" in precisions:
        runs += [("openvino", "fp32")]
        if bf16_unchecked():
            log(f"accuracy: openvino bf16 not measured: {bf16_unchecked()}")
        else:
            runs += [("openvino", "bf16")]
    if "openvino" in backends and "int8" in precisions:
        runs += [("openvino", "int8")]
    from sparc.export.logs import quiet_logger

    log(f"accuracy: {len(runs)} runs over split {split or 'all scenes'} (Detector, memory carried)")
    start = time.perf_counter()
    with quiet_logger("sparc.runtime"):  # the runtime reports every reduced radar cloud: noise here
        metrics, seconds, facts = measure_fn(
            export_dir, checkpoint, dataroot, version, split, max_frames, runs, log
        )
    standard = max(max_frames or 0, GATE_FRAMES)
    rows = judge(metrics, seconds, facts["frames"], standard, tolerances)
    return AccuracyReport(rows=rows, seconds=time.perf_counter() - start, min_frames=standard, **facts)


def _tol(r: dict) -> str:
    if r["tolerance"] is None:
        return "reference"
    return f"|d|<={r['tolerance']:g}" + ("" if r["gating"] else " (info)")


def format_accuracy(report: AccuracyReport) -> str:
    """The table sparc-export prints: one row per backend and precision (dNDS with its bootstrap 95%
    interval, torch's boxes matched), then the verdict line."""
    if report.skipped:
        return report.skipped
    lines = [
        f"accuracy: nuScenes NDS/mAP on {report.frames} frames of {report.split} "
        f"({report.gt_boxes} GT boxes), each next to torch fp32; dNDS 95% interval: paired bootstrap "
        f"over frames ({BOOTSTRAP_RESAMPLES} resamples); boxes: torch's scoring >{BOX_MATCH['min_score']:g} "
        f"matched (same class, centre within {BOX_MATCH['radius_m']:g} m)",
        f"  {'backend':10}{'precision':11}{'NDS':>8}{'mAP':>8}{'dNDS':>9}  {'95% interval':20}"
        f"{'boxes':>8}  {'gate':22}result",
    ]
    for r in report.rows:
        verdict = "-" if r["tolerance"] is None else ("PASS" if r["passed"] else "FAIL")
        verdict += " (limited)" if r.get("limited") else ""
        ci = r.get("dNDS_ci95")
        ci_s = f"[{ci[0]:+.4f}, {ci[1]:+.4f}]" if ci else "-"
        box = r.get("box_match")
        box_s = f"{box['matched']:.1%}" if box else "-"
        lines.append(
            f"  {r['backend']:10}{r['precision']:11}{r['NDS']:8.4f}{r['mAP']:8.4f}{r['dNDS']:+9.4f}  "
            f"{ci_s:20}{box_s:>8}  {_tol(r):22}{verdict}"
        )
    lines.append(format_accuracy_verdict(report))
    return "\n".join(lines)


def format_accuracy_verdict(report: AccuracyReport) -> str:
    if report.skipped:
        return report.skipped
    limited = [f"{r['backend']} {r['precision']}" for r in report.rows if r.get("limited")]
    if report.passed:
        verdict = "accuracy gate PASSED: every exported precision is within its NDS tolerance of torch fp32"
        if not limited:
            return f"{verdict} on {report.frames} frames"
        return (
            f"{verdict}, LIMITED: {report.limited}; {', '.join(limited)} passed on fewer frames than the "
            f"gate's standard (a labelled split of {report.min_frames} frames gives the full verdict)"
        )
    why = "; ".join(
        f"{r['backend']} {r['precision']} NDS {r['NDS']:.4f} vs torch fp32 "
        f"{r['NDS'] - r['dNDS']:.4f} (d {r['dNDS']:+.4f}, tolerance {r['tolerance']:g}): "
        f"{r.get('why') or 'outside tolerance'}"
        for r in report.failed
    )
    return f"ACCURACY GATE FAILED: {why}" + (f" ({report.limited})" if report.limited else "")


def format_accuracy_details(report: AccuracyReport) -> str:
    """The report file's table: per-class AP and the TP errors of every row."""
    if report.skipped:
        return report.skipped
    names = list(report.rows[0]["per_class_AP"]) if report.rows else []
    short = {n: n[:9] for n in names}
    head = f"  {'backend precision':20}{'NDS':>8}{'mAP':>8}" + "".join(f"{short[n]:>10}" for n in names)
    lines = [
        f"Accuracy per class (AP, mean over 0.5/1/2/4 m) on {report.frames} frames of {report.split}",
        head,
    ]
    for r in report.rows:
        aps = "".join(f"{_num(r['per_class_AP'][n]):>10}" for n in names)
        lines.append(f"  {r['backend'] + ' ' + r['precision']:20}{r['NDS']:8.4f}{r['mAP']:8.4f}{aps}")
    metrics = list(report.rows[0]["tp_errors"]) if report.rows else []
    lines.append(f"  {'TP errors':20}" + "".join(f"{m:>12}" for m in metrics))
    for r in report.rows:
        lines.append(
            f"  {r['backend'] + ' ' + r['precision']:20}"
            + "".join(f"{_num(r['tp_errors'][m]):>12}" for m in metrics)
        )
    return "\n".join(lines)


def _num(x) -> str:
    return "nan" if x is None or not np.isfinite(x) else f"{x:.4f}"
