"""One results row per timed configuration: its statistics, what each graph ran in, the matmul peak of
that engine and precision, and the limit (achieved FLOP/s against that peak)."""

from __future__ import annotations

from collections import Counter

from sparc.benchmarks import ladder, matrix, prepare
from sparc.benchmarks.peak import TORCH_DTYPES, effective_peak
from sparc.benchmarks.stats import aggregate, limit
from sparc.runtime.engine.backends.openvino_precision import weight_gemms_only


def merge_peaks(peaks: list[dict]) -> list[dict]:
    """The best measurement per (engine, precision, device, op)."""
    best: dict[tuple, dict] = {}
    for p in peaks:
        key = (p["engine"], p["precision"], p["device"], p.get("op", "MatMul"))
        if key not in best or p["gflops"] > best[key]["gflops"]:
            kept = {k: p[k] for k in ("engine", "precision", "device", "gflops", "n", "by_size")}
            best[key] = {**kept, "op": key[3]}
    return list(best.values())


def peak_of(engine: str, precision: str, device: str, peaks: list[dict], op: str = "MatMul") -> float | None:
    """The measured peak of `op` (MatMul, or Conv) on that engine, precision and device; None if not
    measured (results from before Conv peaks have MatMul peaks only, without an "op")."""
    return next(
        (
            p["gflops"]
            for p in peaks
            if (p["engine"], p["precision"], p["device"], p.get("op", "MatMul"))
            == (engine, precision, device, op)
        ),
        None,
    )


def graph_peaks(
    c: matrix.BenchConfig, ran_as: dict[str, str], peaks: list[dict], costs: dict[str, dict] | None = None
) -> dict[str, float | None]:
    """{graph: the peak of the engine and precision it ran in}: its MatMul peak, mixed with the Conv peak
    by the graph's Conv FLOPs (`peak.effective_peak`; costs: graph_costs_of) where both were measured
    (torch: its dtype; ORT on CUDA: the GPU's peak, measured by torch on the same device). OpenVINO bf16
    of a WEIGHT_GEMMS_ONLY graph: its weight-GEMM FLOPs at the bf16 MatMul peak, the rest at f32's."""
    if c.is_torch:
        return {g: peak_of("torch", TORCH_DTYPES[c.precision], c.device, peaks) for g in ran_as}
    if c.device == "cuda":  # fp32/fp16 graphs; no GPU peak measured for int8
        return {g: peak_of("torch", TORCH_DTYPES.get(c.precision, "?"), "cuda", peaks) for g in ran_as}
    out = {}
    for g, how in ran_as.items():
        engine, _, prec = how.partition("/")
        engine = "onnxruntime" if engine == "ort" else engine
        cost = (costs or {}).get(g, {})
        if engine == "openvino" and weight_gemms_only(g, prec):  # bf16 weight GEMMs, the rest f32
            out[g] = effective_peak(
                peak_of(engine, "fp32", "cpu", peaks),
                peak_of(engine, prec, "cpu", peaks),
                cost.get("flops", 0),
                cost.get("weight_gemm_flops", 0),
            )
            continue
        out[g] = effective_peak(
            peak_of(engine, prec, "cpu", peaks),
            peak_of(engine, prec, "cpu", peaks, "Conv"),
            cost.get("flops", 0),
            cost.get("conv_flops", 0),
        )
    return out


def graph_costs_of(ran_as: dict[str, str], costs: dict, slots: dict[int, int]) -> dict[str, dict]:
    """{graph: FLOPs/bytes} of the exported graphs each graph ran (OpenVINO bf16 and torch: the fp32
    graphs), averaged over the measured frames at the radar slot counts they ran at (`slots`: {slot
    count: frames}; a frame in a radar bucket does the bucket's work, not the full size's)."""
    out = {}
    for g, how in ran_as.items():
        prec = how.partition("/")[2]
        src = prec if prec in costs and not how.startswith("torch") else "fp32"
        by_slots = costs.get(src, {})
        weights = {n: k for n, k in slots.items() if g in by_slots.get(n, {})}
        if not weights:  # frames not recorded (an older worker): the full-size graph
            full = max(by_slots, default=None)
            weights = {full: 1} if full is not None and g in by_slots[full] else {}
        if weights:
            out[g] = _frame_mean([by_slots[n][g] for n in weights], list(weights.values()))
    return out


def _frame_mean(cost_dicts: list[dict], frames: list[int]) -> dict:
    """The frame-weighted mean of cost dicts (their numeric fields, rounded to integers)."""
    total = sum(frames)
    return {k: round(sum(c[k] * n for c, n in zip(cost_dicts, frames)) / total) for k in cost_dicts[0]}


def radar_slots(repeats: list[dict]) -> dict[int, int]:
    """{radar slot count: measured frames} over the repeats (the bucket each frame's graphs ran at)."""
    return dict(sorted(Counter(s for r in repeats for s in r.get("radar_slots", ())).items()))


def _validation(c: matrix.BenchConfig, v: ladder.Verdict, ran: dict[str, str], export) -> dict:
    """The row's verdict; a `best` row takes the agreement of what its graphs ran in."""
    out = v.to_dict()
    if c.precision == "best":
        out["agreement"] = ladder.best_agreement(ran, export)
    return out


def make_row(
    res: dict, export: prepare.ExportInfo, costs: dict, peaks: list[dict], scores: dict | None
) -> dict:
    c: matrix.BenchConfig = res["config"]
    agg = aggregate(res["repeats"])
    ran = ladder.ran_as(res["setup"]["describe"])
    slots = radar_slots(res["repeats"])
    ran_costs = graph_costs_of(ran, costs, slots)
    gpeaks = graph_peaks(c, ran, peaks, ran_costs)
    known = [p for p in gpeaks.values() if p]
    frames_run = sum(r["frames_run"] for r in res["repeats"])
    return {
        **c.to_dict(),
        "export_mode": export.mode,
        "describe": res["setup"]["describe"],
        "validation": _validation(c, res["verdict"], ran, export),
        "ran_as": ran,
        "accuracy": scores,
        "pid": res["setup"]["pid"],
        "torch_loaded": any(r["torch_loaded"] for r in res["repeats"]),
        "repeat_windows": [[r["started"], r["ended"]] for r in res["repeats"]],
        "load_average_1min": [r["load_average"] for r in res["repeats"]],
        "setup_s": res["setup"]["setup_s"],
        "peak_rss_mb": max(r["rss_mb"] for r in res["repeats"]),
        "frames_measured": agg.pop("frames_measured"),
        "repeats": len(res["repeats"]),
        "frames_failed": frames_run - sum(r["frames_ok"] for r in res["repeats"]),
        "frame_issues": sorted({x for r in res["repeats"] for x in r["reasons"]})[:5],
        "peak_gflops": max(known) if known else float("nan"),
        **agg,
        "radar_slots": {str(n): k for n, k in slots.items()},
        "limit": limit(agg["stages"], ran_costs, gpeaks),
        **(
            {"cuda_peak_mb": max(r.get("cuda_peak_mb", 0) for r in res["repeats"])}
            if c.device == "cuda"
            else {}
        ),
        **({"compile": res["setup"]["describe"]["compile"]} if "compile" in res["setup"]["describe"] else {}),
    }
