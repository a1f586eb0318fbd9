"""Radar shape buckets: the radar encoder and fusion decoder exported at fewer radar slots, and proven
equal to the full-size graphs on the valid points (`sparc.export.buckets`, in the `export/` folder via
setup.py's package-dir mapping).

Sizes: `sparc.spec.default_radar_buckets` (256, 512, 768, 1024, 1536 under nuScenes' 2048 slots; plus 2048 under
TruckScenes' 4096) or `sparc-export --radar-buckets`. Each bucket is a pair of static graphs, written as
PRECISION/p<slots>/<graph>.onnx and listed in the manifest (`precisions.<p>.radar_buckets`).

- Fixed buckets rather than a dynamic point axis. Measured on the reduced tiny and small configs
  (2-core Xeon shared with a training run, nice 19, 1 thread, median of 41, so only rough): ONNX
  Runtime ran the dynamic radar encoder as fast as the static one, OpenVINO 1.1-1.7x slower at 6 of 8
  sizes (256-2048); the dynamic decoder exported and ran on both. The dynamic radar encoder did not
  export at all until `sparc::KNN`'s k = min(k, P) was made static, and a dynamic axis would change
  every static-shape contract at once (sparc.spec's int shapes, strict shape inference, the FP16 and
  INT8 passes, feed checks, TensorRT engines). Buckets keep each graph static and go through the
  unchanged pipeline.
- Graphs: the stage modules of the same weights at the bucket's slot count
  (`sparc.model.with_radar_points`), traced like the full-size ones. FP16 bucket graphs keep the
  full-size graph's measured FP32 nodes node for node (a trace at another P has the same nodes in the
  same order but for a few the exporter folds at one size only; only the counters in their names
  shift), so the FP16 measurement is not repeated (`mapped_keep`); a bucket whose node sequence
  differs more gets no FP16 graphs (logged). INT8 has no buckets (its
  calibration and exclusions are per graph): INT8 runs at full size.
- Validation (`validate_buckets`): every validation frame cut to at most 3/4 of the bucket's slots
  (so the bucket's own padded tail is exercised), fed to the full-size pair and the bucket's pair with
  the same camera features (torch FP32's) and the same memory (the full-size chain's); radar_feats is
  compared on the valid rows, every decoder output whole, against the export's same-input tolerances
  ("fp32", or "fp16" for FP16 graphs). A failing bucket fails the export.
"""

from __future__ import annotations

import difflib
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx

from sparc.export.graphs import check_model, export_graph
from sparc.export.precision import convert_to_fp16
from sparc.export.validate import OutputCheck, Report, compare_chains, ort_runner, summary_rows
from sparc.model import with_radar_points
from sparc.runtime.preprocess.radar_order import RadarOrder
from sparc.spec import BUCKET_GRAPHS, bucket_config, graph_specs, initial_state

FILL = 0.75  # validation feeds a bucket at most this fraction of its slots (its padded tail runs too)
MAX_UNALIGNED = 0.02  # of a graph's nodes, without a counterpart at the other size, for FP16 buckets


def bucket_file(precision: str, points: int, graph: str) -> str:
    """The graph file of a radar bucket, relative to the export directory."""
    return f"{precision}/p{points}/{graph}.onnx"


def _save(model: onnx.ModelProto, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))


def export_fp32_buckets(
    model, sizes, ops_mode: str, opset: int, tmp: Path, log: Callable[[str], None]
) -> dict[int, dict[str, onnx.ModelProto]]:
    """{slots: {graph: FP32 model}} of BUCKET_GRAPHS at each bucket size, written under tmp."""
    out = {}
    for points in sizes:
        start = time.perf_counter()
        resized = with_radar_points(model, points)
        specs = graph_specs(resized.cfg, "fp32")
        out[points] = {}
        for graph in BUCKET_GRAPHS:
            m = export_graph(resized.stage(graph), specs[graph], ops_mode=ops_mode, opset=opset)
            _save(m, tmp / bucket_file("fp32", points, graph))
            out[points][graph] = m
        log(
            f"      radar bucket {points}: fp32 {' and '.join(BUCKET_GRAPHS)}, {time.perf_counter() - start:.1f} s"
        )
    return out


def mapped_keep(full: onnx.ModelProto, bucket: onnx.ModelProto, keep: set[str]) -> set[str] | None:
    """The bucket graph's nodes at the positions of the full-size graph's `keep` nodes, the two node
    sequences (op types in order) aligned. A trace at another slot count may lose or gain a node the
    exporter folds at one size only (large's radar encoder at 256 slots: one Unsqueeze + Expand pair
    fewer); bucket nodes without a counterpart are kept FP32 too (unmeasured), kept full-size nodes
    without one have nothing to keep. None when more than MAX_UNALIGNED of the nodes do not align."""
    a = [(n.op_type, n.domain) for n in full.graph.node]
    b = [(n.op_type, n.domain) for n in bucket.graph.node]
    pairs = _aligned(a, b)
    if max(len(a), len(b)) - len(pairs) > MAX_UNALIGNED * max(len(a), len(b), 1):
        return None
    aligned = {j for _, j in pairs}
    mapped = {bucket.graph.node[j].name for i, j in pairs if full.graph.node[i].name in keep}
    return mapped | {n.name for j, n in enumerate(bucket.graph.node) if j not in aligned}


def _aligned(a: list, b: list) -> list[tuple[int, int]]:
    """(i, j) index pairs of equal items of `a` and `b` in order: the common prefix and suffix, then
    difflib's matching blocks in between (on the whole of two repetitive sequences its longest-block
    rule may pair a shifted copy)."""
    head = 0
    while head < min(len(a), len(b)) and a[head] == b[head]:
        head += 1
    tail = 0
    while tail < min(len(a), len(b)) - head and a[-1 - tail] == b[-1 - tail]:
        tail += 1
    mid_a, mid_b = a[head : len(a) - tail], b[head : len(b) - tail]
    blocks = difflib.SequenceMatcher(None, mid_a, mid_b, autojunk=False).get_matching_blocks()
    pairs = [(i, i) for i in range(head)]
    pairs += [(head + i + k, head + j + k) for i, j, size in blocks for k in range(size)]
    return pairs + [(len(a) - tail + k, len(b) - tail + k) for k in range(tail)]


def fp16_buckets(
    cfg, models32: dict, buckets32: dict, kept: list[dict], tmp: Path, log: Callable[[str], None]
) -> dict[int, list[str]]:
    """{slots: [graph]} of the FP16 bucket graphs, made with the full-size FP16 graphs' kept FP32 nodes
    (export_fp16's "kept" records) and written under tmp; a bucket whose graphs do not line up is left
    out."""
    out, full = {}, {}
    for points, graphs in buckets32.items():
        specs = graph_specs(bucket_config(cfg, points), "fp16")
        converted = {}
        for graph, m32 in graphs.items():
            if graph not in full:  # one read of each full-size graph (models32 may load from files)
                full[graph] = models32[graph]
            keep = mapped_keep(full[graph], m32, {k["node"] for k in kept if k["graph"] == graph})
            if keep is None:
                log(f"      radar bucket {points}: no fp16 graphs ({graph}'s nodes differ from full size)")
                break
            converted[graph] = convert_to_fp16(m32, specs[graph], keep)
            check_model(converted[graph], specs[graph])
        else:
            for graph, m16 in converted.items():
                _save(m16, tmp / bucket_file("fp16", points, graph))
            out[points] = list(converted)
    return out


def cut_radar(frame: dict, cfg, points: int, keep: int) -> tuple[dict, dict]:
    """(full-size, bucket) radar inputs holding the frame's first `keep` valid points, valid first, and
    their index inputs (the runtime's RadarOrder at each slot count)."""
    rows = np.nonzero(frame["radar_valid"])[0][:keep]

    def slots(p: int) -> dict:
        pts = np.zeros((p, 7), np.float32)  # (P, 7)
        pts[: len(rows)] = frame["radar_points"][rows]
        valid = np.zeros(p, bool)  # (P,)
        valid[: len(rows)] = True
        return {"radar_points": pts, "radar_valid": valid, **RadarOrder(bucket_config(cfg, p))(pts, valid)}

    return slots(cfg.max_radar_points), slots(points)


def _run_pair(run, specs: dict, available: dict) -> dict:
    """Radar encoder then decoder on `available` (cast to the specs' dtypes); every output by name."""
    outs = {}
    for graph in BUCKET_GRAPHS:
        have = {**available, **outs}
        feeds = {t.name: np.ascontiguousarray(have[t.name], dtype=t.dtype) for t in specs[graph].inputs}
        outs.update(run(graph, feeds))
    return outs


def bucket_chains(cfg, precision: str, runs: tuple, points: int, frames: list, chain32: list):
    """(full-size outputs, bucket outputs) per frame, radar_feats cut to the valid rows; both on the
    torch FP32 camera features and the full-size chain's memory. runs: (full-size, bucket) runners."""
    full_specs, bucket_specs = graph_specs(cfg, precision), graph_specs(bucket_config(cfg, points), precision)
    dec = full_specs["fusion_decoder"]
    state, ref, test = initial_state(dec), [], []
    for frame, torch_outs in zip(frames, chain32):
        keep = min(int(frame["radar_valid"].sum()), int(points * FILL))
        full_in, bucket_in = cut_radar(frame, cfg, points, keep)
        camera = {t.name: torch_outs[t.name] for t in full_specs["camera_backbone"].outputs}
        r = _run_pair(runs[0], full_specs, {**frame, **camera, **state, **full_in})
        t = _run_pair(runs[1], bucket_specs, {**frame, **camera, **state, **bucket_in})
        for outs in (r, t):
            outs["radar_feats"] = outs["radar_feats"][:keep]  # (keep, C_r): the valid rows
        state = {s_in: r[s_out] for s_in, s_out in dec.state_pairs()}
        ref.append({**camera, **r})
        test.append({**camera, **t})
    return ref, test


def validate_buckets(
    cfg, tmp: Path, buckets: dict[str, tuple[int, ...]], frames, desc: str, chain32, log=print
) -> tuple[dict, list[OutputCheck]]:
    """Each precision's buckets against its full-size graphs (module docstring); returns the manifest
    record {"passed", "frames", "rule", "buckets": {precision: {slots: {"passed", "worst"}}}} and
    every check (for the report file)."""
    record = {"frames": desc, "rule": f"each frame cut to <= {FILL:.0%} of the bucket's slots", "buckets": {}}
    checks: list[OutputCheck] = []
    for prec, sizes in buckets.items():
        full = ort_runner({g: str(tmp / prec / f"{g}.onnx") for g in BUCKET_GRAPHS})
        for points in sizes:
            bucket = ort_runner({g: str(tmp / bucket_file(prec, points, g)) for g in BUCKET_GRAPHS})
            ref, test = bucket_chains(cfg, prec, (full, bucket), points, frames, chain32)
            del bucket  # its sessions end here, before the next bucket's are opened
            src = f"onnxruntime {prec} radar bucket {points} vs full size, same radar points"
            mine = compare_chains(cfg, ref, test, prec, src, judge="fp32" if prec == "fp32" else "fp16")
            mine = [c for c in mine if c.graph in BUCKET_GRAPHS]
            rows = summary_rows(Report(checks=mine), prec)
            entry = {
                "passed": all(r["passed"] for r in rows),
                "worst": {r["graph"]: r["worst"] for r in rows},
            }
            record["buckets"].setdefault(prec, {})[str(points)] = entry
            checks += mine
            log(format_bucket(prec, points, rows))
    record["passed"] = all(e["passed"] for per in record["buckets"].values() for e in per.values())
    return record, checks


def failed_buckets(record: dict) -> list[str]:
    """ "<precision> radar bucket <slots>" of each bucket that failed (validate_buckets' record)."""
    per_precision = record.get("buckets", {}).items()
    return [f"{p} radar bucket {n}" for p, per in per_precision for n, e in per.items() if not e["passed"]]


def _verdict(row: dict) -> str:
    """PASS / FAIL, or "info, judged through the detections" for a graph with no gating output."""
    if not row["gates"]:
        return "info, judged through the detections"
    return "PASS" if row["passed"] else "FAIL"


def format_bucket(precision: str, points: int, rows: list[dict]) -> str:
    """One line per bucket: each graph's verdict and worst metric against its tolerance."""
    parts = [f"{r['graph']} {_verdict(r)} ({r['worst'][:90]})" for r in rows]
    return f"  radar bucket {points:>5} {precision}: " + ", ".join(parts)
