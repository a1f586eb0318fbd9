"""Scaling sweep: radar encoder and fusion decoder latency as radar points and queries grow.

Each sweep point is its own export (static shapes: the radar slot count P and the query count Q are
baked into the graphs), made through the export API with the variant's checkpoint and only P or Q
changed; the camera graph does not depend on either and is linked from the variant's export. Every
point runs in its own ONNX Runtime worker (FP32, sequential thread budget) on a seeded random frame:
all P slots valid in the points sweep, `query_sweep_points` valid points in the queries sweep, random
image features (the camera is not part of the sweep). Rounds are interleaved across the points like
the main benchmark. The growth exponent b of latency ~ size^b is fitted on log-log axes, for the
measured latency and for the FLOPs counted from the graphs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sparc.benchmarks import flops, prepare
from sparc.benchmarks.coordinator import WorkerProcess, interleave
from sparc.benchmarks.stats import growth_exponent, stage_stats

DEFAULT_POINTS = (256, 512, 1024, 2048, 4096)
DEFAULT_QUERIES = (300, 600, 900, 1200, 1800)


@dataclass(frozen=True)
class SweepPoint:
    axis: str  # "points" or "queries"
    size: int
    export_dir: Path
    graphs: tuple[str, ...]
    valid_points: int

    @property
    def label(self) -> str:
        return f"{self.axis}={self.size}"


def plan(
    cache: Path,
    checkpoint: Path,
    base: prepare.ExportInfo,
    cfg,
    points,
    queries,
    query_sweep_points: int,
    log=print,
) -> list[SweepPoint]:
    """Exports every sweep point (cached) and returns them in sweep order."""
    out = []
    for p in points:
        same = p == cfg.max_radar_points
        export = (
            base.export_dir
            if same
            else prepare.ensure_sweep_export(
                cache,
                checkpoint,
                base.export_dir,
                {"max_radar_points": p},
                ("radar_encoder", "fusion_decoder"),
                log,
            )
        )
        out.append(SweepPoint("points", p, export, ("radar_encoder", "fusion_decoder"), p))
    for q in queries:
        same = q == cfg.num_queries
        export = (
            base.export_dir
            if same
            else prepare.ensure_sweep_export(
                cache, checkpoint, base.export_dir, {"num_queries": q}, ("fusion_decoder",), log
            )
        )
        out.append(
            SweepPoint(
                "queries", q, export, ("fusion_decoder",), min(query_sweep_points, cfg.max_radar_points)
            )
        )
    return out


def _graph_costs(point: SweepPoint) -> dict[str, dict]:
    from sparc.runtime.engine.manifest import Manifest

    m = Manifest.load(point.export_dir)
    return {g: cost_dict(flops.count(str(m.graph_path(g, "fp32")))) for g in point.graphs}


def cost_dict(cost: flops.GraphCost) -> dict:
    return {
        "flops": int(cost.flops),
        "conv_flops": int(cost.by_op.get("Conv", 0)),  # the part a Conv peak applies to
        "weight_gemm_flops": int(cost.weight_gemm_flops),  # the part OpenVINO bf16 runs in bf16 (decoder)
        "bytes_moved": int(cost.bytes_moved),
        "bytes_min": int(cost.bytes_min),
    }


def _run_axis(points: list[SweepPoint], rounds: int, logs: Path, log) -> dict[str, dict]:
    """{point label: {graph: stats}} for one axis, interleaved over `rounds` rounds."""
    workers: dict[str, WorkerProcess] = {}
    results: dict[str, dict[str, list[list[float]]]] = {}
    errors: dict[str, str] = {}
    by_label = {p.label: p for p in points}
    try:
        for p in points:
            w = WorkerProcess(p.label, logs / f"sweep-{p.label}.log")
            w.call(
                {
                    "op": "setup",
                    "config": {
                        "backend": "ort",
                        "mode": "ort",
                        "precision": "fp32",
                        "schedule": "sequential",
                        "device": "cpu",
                        "export_dir": str(p.export_dir),
                    },
                }
            )
            workers[p.label] = w
            results[p.label] = {g: [] for g in p.graphs}

        def on_result(label: str, r: int, doc: dict) -> None:
            results[label][doc["graph"]].append(doc["ms"])

        for graph in ("radar_encoder", "fusion_decoder"):
            todo = {
                lab: w for lab, w in workers.items() if graph in by_label[lab].graphs and lab not in errors
            }
            first: set[str] = set()

            def command(label: str, graph=graph, first=first) -> dict:
                warm = 0 if label in first else 1
                first.add(label)
                return {
                    "op": "graph",
                    "graph": graph,
                    "reps": 1,
                    "warmup": warm,
                    "points": by_label[label].valid_points,
                }

            interleave(
                todo,
                rounds,
                command,
                lambda lab, r, doc, g=graph: on_result(lab, r, {**doc, "graph": g}),
                lambda lab, e: errors.__setitem__(lab, str(e)),
                pause_s=0.2,
                log=log,
            )
    finally:
        for w in workers.values():
            w.close()
    out = {}
    for lab, graphs in results.items():
        out[lab] = {g: stage_stats([v for r in reps for v in r], reps) for g, reps in graphs.items() if reps}
        if lab in errors:
            out[lab]["error"] = errors[lab]
    return out


def run(points: list[SweepPoint], rounds: int, logs: Path, variant: str, log=print) -> dict:
    """Measures every sweep point; returns the "scaling" object of the results JSON."""
    doc = {
        "variant": variant,
        "backend": "ort",
        "precision": "fp32",
        "schedule": "sequential",
        "rounds": rounds,
        "note": "ONNX Runtime FP32 on seeded random frames; camera features random (the camera is not "
        "swept); points sweep: every radar slot valid; queries sweep: the variant's radar slots",
        "axes": {},
    }
    for axis in ("points", "queries"):
        pts = [p for p in points if p.axis == axis]
        if not pts:
            continue
        log(f"scaling sweep over {axis}: {[p.size for p in pts]}")
        measured = _run_axis(pts, rounds, logs, log)
        rows = []
        for p in pts:
            costs = _graph_costs(p)
            rows.append(
                {
                    "size": p.size,
                    "valid_points": p.valid_points,
                    "graphs": {g: {**measured[p.label].get(g, {}), **costs[g]} for g in p.graphs},
                    **({"error": measured[p.label]["error"]} if "error" in measured[p.label] else {}),
                }
            )
        doc["axes"][axis] = {"rows": rows, "exponents": _exponents(rows, pts[0].graphs)}
    return doc


def _exponents(rows: list[dict], graphs: tuple[str, ...]) -> dict:
    """Fitted growth exponents of latency (p50), FLOPs and bytes per graph, over the whole range and
    between neighbouring sizes."""
    out = {}
    for g in graphs:
        ok = [r for r in rows if "p50" in r["graphs"].get(g, {})]
        sizes = [r["size"] for r in ok]
        lat = [r["graphs"][g]["p50"] for r in ok]
        out[g] = {
            "latency": growth_exponent(sizes, lat),
            "flops": growth_exponent(sizes, [r["graphs"][g]["flops"] for r in ok]),
            "bytes_moved": growth_exponent(sizes, [r["graphs"][g]["bytes_moved"] for r in ok]),
            # between neighbouring sizes: where in the range the growth steepens
            "latency_local": [growth_exponent(sizes[i : i + 2], lat[i : i + 2]) for i in range(len(ok) - 1)],
        }
    return out
