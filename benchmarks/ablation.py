"""The sensor ablation table of a checkpoint: `python -m sparc.benchmarks.ablation`.

    python -m sparc.benchmarks.ablation CHECKPOINT --data ROOT [ROOT ...] [--split synthetic_all]
        [--version v1.0-mini] [--ablations full "no radar" ...] [-o OUT] [--threads 2]

Per recording (one row group each: a style of held-out drive), per ablation of
`sparc.train.ablation.ABLATIONS` (full, no radar, cameras mid-grey, one camera missing, one radar
missing): NDS, mAP, the TP errors, AP per class, ATE per class, and for the full model the ATE and recall
against the ground truth's radar point count. The verdict line says whether both sensors matter:
the camera-only NDS (no radar) and the NDS lost with grey cameras, against `CAMERA_ONLY_NDS` and
`GREY_DROP`. Writes OUT/ablation.json and OUT/ablation.md; OUT defaults to
benchmarks/results/<cpu class>-<cores>core (torch FP32 on the CPU: the numbers do not depend on the
CPU, the folder is the one every result of a run on this machine goes to).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from sparc.benchmarks import meta
from sparc.benchmarks.cpu_class import classify, results_folder
from sparc.checkpoint import checkpoint_sha256, load_model
from sparc.runtime.engine.execution import cpu_cores
from sparc.runtime.eval.metrics import evaluate, load_ground_truth
from sparc.train.ablation import ABLATIONS, ate_by_radar_points, predict_ablations
from sparc.train.data import TrainFrames

RESULTS = Path(__file__).parent / "results"
SCHEMA = "sparc-ablation/1"
CAMERA_ONLY_NDS = 0.15  # the cameras alone must detect: NDS with every radar sweep removed
GREY_DROP = 0.10  # the cameras must carry what the radar cannot: NDS lost with every image mid-grey


def score(results: dict, dataroot: str, version: str, split: str) -> dict:
    """NDS, mAP, TP errors, AP and ATE per class of one ablation's submission."""
    m = evaluate(results, load_ground_truth(dataroot, version, split))
    return {
        "NDS": m.nds,
        "mAP": m.mean_ap,
        "tp_errors": m.tp_errors,
        "class_AP": m.class_ap,
        "class_ATE": {n: tp["trans_err"] for n, tp in m.class_tp.items()},
        "num_gt": m.num_gt,
        "samples": m.samples,
    }


def ablate_recording(model, dataroot: str, version: str, split: str, ablations) -> dict:
    """Every ablation's scores on one recording, and the full model's ATE by radar point count."""
    t0 = time.perf_counter()
    frames = TrainFrames(dataroot, version, split, model.cfg, cache_frames=0, with_targets=False)
    results = predict_ablations(model, frames, ablations)
    rows = {name: score(res, dataroot, version, split) for name, res in results.items()}
    first = ablations[0].name
    return {
        "dataroot": str(dataroot),
        "split": split,
        "frames": len(frames),
        "seconds": round(time.perf_counter() - t0, 1),
        "ablations": rows,
        "ate_by_radar_points": {
            "ablation": first,
            "bins": ate_by_radar_points(results[first], dataroot, version, split),
        },
    }


def verdict(recordings: list[dict]) -> dict:
    """Both sensors matter when, on every recording, no-radar NDS >= CAMERA_ONLY_NDS and grey cameras
    lose >= GREY_DROP of NDS."""
    checks = []
    for rec in recordings:
        ab = rec["ablations"]
        if not {"full", "no radar", "cameras mid-grey"} <= set(ab):
            continue
        full, no_radar, grey = ab["full"]["NDS"], ab["no radar"]["NDS"], ab["cameras mid-grey"]["NDS"]
        checks.append(
            {
                "dataroot": rec["dataroot"],
                "camera_only_ok": no_radar >= CAMERA_ONLY_NDS,
                "grey_drop_ok": full - grey >= GREY_DROP,
                "no_radar_NDS": no_radar,
                "grey_drop": full - grey,
            }
        )
    ok = bool(checks) and all(c["camera_only_ok"] and c["grey_drop_ok"] for c in checks)
    return {"both_sensors_matter": ok, "checks": checks}


def _f(x: float, nd: int = 3) -> str:
    return "-" if x != x else f"{x:.{nd}f}"  # NaN: no match or no GT


def markdown(doc: dict) -> str:
    """The table: verdict first, then per recording the ablations, per class AP / ATE and ATE by radar
    points."""
    v = doc["verdict"]
    lines = [
        f"# Sensor ablations of {doc['checkpoint']['path']}",
        "",
        f"**Both sensors matter: {'yes' if v['both_sensors_matter'] else 'no'}** (no-radar NDS >= "
        f"{CAMERA_ONLY_NDS}, grey cameras lose >= {GREY_DROP} NDS, on every recording)",
        "",
    ]
    for rec in doc["recordings"]:
        ab = rec["ablations"]
        lines += [f"## {rec['dataroot']} ({rec['split']}, {rec['frames']} frames)", ""]
        lines += ["| ablation | NDS | mAP | mATE m | mASE | mAOE | mAVE |", "|---|---|---|---|---|---|---|"]
        for name, r in ab.items():
            e = r["tp_errors"]
            lines.append(
                f"| {name} | {_f(r['NDS'])} | {_f(r['mAP'])} | {_f(e['trans_err'], 2)} | {_f(e['scale_err'], 2)} "
                f"| {_f(e['orient_err'], 2)} | {_f(e['vel_err'], 2)} |"
            )
        full = next(iter(ab.values()))
        lines += ["", "| class | AP | ATE m |", "|---|---|---|"]
        lines += [
            f"| {c} | {_f(full['class_AP'][c])} | {_f(full['class_ATE'][c], 2)} |" for c in full["class_AP"]
        ]
        lines += [
            "",
            "| GT radar points | GT boxes | recall | recall, any class | ATE m | along heading m | across m |",
        ]
        lines += ["|---|---|---|---|---|---|---|"]
        lines += [
            f"| {b['radar_points']} | {b['gt_boxes']} | {_f(b['recall'])} "
            f"| {_f(b['recall_any_class'])} | {_f(b['ate_m'], 2)} "
            f"| {_f(b['along_m'], 2)} | {_f(b['across_m'], 2)} |"
            for b in rec["ate_by_radar_points"]["bins"]
        ]
        lines.append("")
    return "\n".join(lines)


def parse_args(argv):
    p = argparse.ArgumentParser(
        prog="python -m sparc.benchmarks.ablation", description=__doc__.split("\n")[0]
    )
    p.add_argument("checkpoint")
    p.add_argument(
        "--data", nargs="+", required=True, metavar="DATAROOT", help="held-out recordings, one row group each"
    )
    p.add_argument("--version", default="v1.0-mini")
    p.add_argument("--split", default="synthetic_all")
    names = [a.name for a in ABLATIONS]
    p.add_argument("--ablations", nargs="+", default=names, choices=names, help="default: all")
    p.add_argument(
        "-o", "--out", type=Path, default=None, help="default benchmarks/results/<cpu class>-<cores>core"
    )
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    return p.parse_args(argv)


def main(argv=None) -> int:
    a = parse_args(argv)
    torch.set_num_threads(a.threads)
    out = a.out or RESULTS / results_folder(classify(), cpu_cores())
    model = load_model(a.checkpoint)
    ablations = [x for x in ABLATIONS if x.name in a.ablations]
    recordings = [ablate_recording(model, root, a.version, a.split, ablations) for root in a.data]
    doc = {
        "schema": SCHEMA,
        "checkpoint": {"path": a.checkpoint, "sha256": checkpoint_sha256(a.checkpoint)},
        "machine": meta.machine(),
        "verdict": verdict(recordings),
        "recordings": recordings,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablation.json").write_text(json.dumps(doc, indent=1))
    text = markdown(doc)
    (out / "ablation.md").write_text(text)
    print("\n".join(text.splitlines()[:3]))
    print(f"wrote {out / 'ablation.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
