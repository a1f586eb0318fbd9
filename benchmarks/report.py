"""The benchmark's outputs: the results JSON (with its schema), the markdown tables and the ratios.

JSON: one document, `SCHEMA_ID`, with "meta" (machine, CPU flags, versions, git commit, date, command,
load), "settings" (with "configurations": the planned list, timed or not), "peaks", "exports", "rows"
(one per timed configuration; every statistic a number; its "validation" verdict, "ran_as" per graph
and "accuracy": NDS/mAP/AMOTA or null), "failed" (configurations not timed, with why: "skipped" ones
were ruled out by the export's validation), "accuracy" (the scorers and the recording, or null),
"ratios", "scaling" and "gpu". `check_schema(doc)` lists every missing or mistyped field.

Markdown: the precision ladder first (every planned configuration in the declared order, with its
validation, what each graph ran in, frame latency, the ratio to torch eager FP32 and the accuracy
columns), then the per-stage latency, ratios, the limit (FLOPs and fraction of peak), scaling and every
statistic.
"""

from __future__ import annotations

import math
from numbers import Real

from sparc.benchmarks.ladder import ran_as_text
from sparc.benchmarks.stats import GRAPH_STAGES, ratio

SCHEMA_ID = "sparc-bench/1"
NUM, STR, INT, LIST, DICT, BOOL = "number", "string", "integer", "list", "dict", "bool"
STATS = {k: NUM for k in ("mean", "p50", "p90", "p99", "max", "min", "noise_min", "noise_max")} | {
    "n": INT,
    "repeat_p50": [NUM],
}
LIMIT = {k: NUM for k in ("achieved_gflops", "achieved_gbytes_s", "peak_gflops", "fraction_of_peak")} | {
    "flops": INT,
    "bytes_moved": INT,
}
ROW = {
    "variant": STR,
    "backend": STR,
    "precision": STR,
    "schedule": STR,
    "device": STR,
    "label": STR,
    "export_mode": STR,
    "describe": DICT,
    "setup_s": NUM,
    "peak_rss_mb": NUM,
    "frames_measured": INT,
    "frames_failed": INT,
    "repeats": INT,
    "peak_gflops": NUM,
    "pid": INT,
    "torch_loaded": BOOL,
    "repeat_windows": [[NUM]],
    "frame_issues": [STR],
    "load_average_1min": [NUM],
    "stages": {"*": STATS},
    "frame_latency": STATS,
    "frame_wall": STATS,
    "sum_of_stages": STATS,
    "concurrency_saved": STATS,
    "throughput_fps": {"mean": NUM, "noise_min": NUM, "noise_max": NUM},
    "limit": {"*": LIMIT},
    "validation": {"status": STR, "detail": STR, "agreement": STR},
    "ran_as": {"*": STR},
}
ROW_ACCURACY = {"results": STR, "frames": INT, "NDS": NUM, "mAP": NUM}
ACCURACY = {"recording": STR, "split": STR, "scorers": {"detection": STR}, "labelled": BOOL, "note": STR}
RATIO = {
    "name": STR,
    "variant": STR,
    "metric": STR,
    "numerator": STR,
    "denominator": STR,
    "value": NUM,
    "low": NUM,
    "high": NUM,
    "meaning": STR,
}
SCHEMA = {
    "schema": STR,
    "meta": {
        "command": STR,
        "date": STR,
        "python_executable": STR,
        "machine": {
            "platform": STR,
            "cores": INT,
            "cpu": {"model": STR, "key_flags": [STR], "flags": [STR]},
            "ort_providers": [STR],
        },
        "versions": {"python": STR, "onnxruntime": STR, "numpy": STR},
        "git": {"commit": STR, "dirty_files": [STR]},
        "load_average_before": [NUM],
        "load_average_after": [NUM],
    },
    "settings": {
        "variants": [STR],
        "backends": [STR],
        "precisions": [STR],
        "schedules": [STR],
        "device": STR,
        "frames": INT,
        "warmup": INT,
        "repeats": INT,
        "full_matrix": BOOL,
        "export_mode": STR,
        "recording": STR,
        "configurations": [{"label": STR, "variant": STR, "backend": STR, "precision": STR, "schedule": STR}],
    },
    "peaks": [{"engine": STR, "precision": STR, "device": STR, "gflops": NUM, "n": INT}],
    "exports": {"*": {"export_dir": STR, "mode": STR, "precisions": [STR], "notes": [STR]}},
    "rows": [ROW],
    "failed": [{"label": STR, "error": STR}],
    "ratios": [RATIO],
    "gpu": {"device": STR, "cuda_available": BOOL, "note": STR},
}
SCALING = {
    "variant": STR,
    "rounds": INT,
    "note": STR,
    "axes": {
        "*": {
            "rows": [
                {
                    "size": INT,
                    "valid_points": INT,
                    "graphs": {"*": {**STATS, "flops": INT, "bytes_moved": INT}},
                }
            ],
            "exponents": {"*": {"latency": NUM, "flops": NUM, "bytes_moved": NUM, "latency_local": [NUM]}},
        }
    },
}


def _type_ok(value, kind: str) -> bool:
    if kind == NUM:
        return isinstance(value, Real) and not isinstance(value, bool)
    if kind == INT:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, {STR: str, LIST: list, DICT: dict, BOOL: bool}[kind])


def check_schema(doc, schema=None, path: str = "") -> list[str]:
    """Every field of `schema` missing from `doc` or of the wrong type, as "path: problem" strings.

    A dict schema lists required keys ("*" = every key of the doc); a one-element list schema means
    a list of such items; a string is a type name."""
    schema = SCHEMA if schema is None else schema
    if isinstance(schema, str):
        return (
            [] if _type_ok(doc, schema) else [f"{path or '/'}: expected {schema}, got {type(doc).__name__}"]
        )
    if isinstance(schema, list):
        if not isinstance(doc, list):
            return [f"{path}: expected a list, got {type(doc).__name__}"]
        return [p for i, item in enumerate(doc) for p in check_schema(item, schema[0], f"{path}[{i}]")]
    if not isinstance(doc, dict):
        return [f"{path}: expected an object, got {type(doc).__name__}"]
    problems = []
    for key, sub in schema.items():
        if key == "*":
            problems += [p for k, v in doc.items() for p in check_schema(v, sub, f"{path}/{k}")]
        elif key not in doc:
            problems.append(f"{path}/{key}: missing")
        else:
            problems += check_schema(doc[key], sub, f"{path}/{key}")
    if path == "" and schema is SCHEMA:
        problems += _optional_parts(doc)
    return problems


def _optional_parts(doc: dict) -> list[str]:
    """The parts that may be null: scaling, the accuracy section and each row's accuracy."""
    problems = []
    if doc.get("scaling") is not None:
        problems += check_schema(doc["scaling"], SCALING, "/scaling")
    if doc.get("accuracy") is not None:
        problems += check_schema(doc["accuracy"], ACCURACY, "/accuracy")
    for i, r in enumerate(doc.get("rows", [])):
        acc = r.get("accuracy") if isinstance(r, dict) else None
        if acc is not None and "error" not in acc:
            problems += check_schema(acc, ROW_ACCURACY, f"/rows[{i}]/accuracy")
    return problems


# --- ratios -----------------------------------------------------------------------------------------------


def _find(
    rows: list[dict], variant: str, backend: str, precision: str | None = None, schedule: str | None = None
) -> dict | None:
    for r in rows:
        if (
            r["variant"] == variant
            and r["backend"] == backend
            and precision in (None, r["precision"])
            and schedule in (None, r["schedule"])
        ):
            return r
    return None


def _best(rows: list[dict], variant: str, backends: tuple[str, ...]) -> dict | None:
    """The configuration with the shortest median frame wall time (highest throughput)."""
    cands = [
        r for r in rows if r["variant"] == variant and r["backend"] in backends and r["frame_wall"]["n"] > 0
    ]
    return min(cands, key=lambda r: r["frame_wall"]["p50"], default=None)


def _ratio_row(name: str, variant: str, metric: str, slow: dict, fast: dict, meaning: str) -> dict:
    """slow / fast at the metric's p50: > 1 means `fast` takes less time."""
    num, den = _metric(slow, metric), _metric(fast, metric)
    value, low, high = ratio(num, den)
    return {
        "name": name,
        "variant": variant,
        "metric": metric,
        "numerator": slow["label"],
        "denominator": fast["label"],
        "value": value,
        "low": low,
        "high": high,
        "meaning": meaning,
    }


def _metric(row: dict, metric: str) -> dict:
    return row["stages"][metric] if metric in row["stages"] else row[metric]


def ratios(rows: list[dict]) -> list[dict]:
    """The ratios that matter, per variant: ORT vs torch eager, ORT vs the best torch, schedules."""
    out = []
    torch_backends = ("torch-eager", "torch-bf16", "torch-fp16")
    for v in dict.fromkeys(r["variant"] for r in rows):
        ort_seq = _find(rows, v, "ort", "fp32", "sequential")
        eager = _find(rows, v, "torch-eager", schedule="sequential") or _find(rows, v, "torch-eager")
        if ort_seq and eager:
            out.append(
                _ratio_row(
                    "ORT vs torch eager",
                    v,
                    "frame_latency",
                    eager,
                    ort_seq,
                    "torch eager FP32 frame latency / ORT FP32 frame latency, both sequential "
                    "(> 1: ORT is faster)",
                )
            )
            out += [
                _ratio_row(f"ORT vs torch eager: {g}", v, g, eager, ort_seq, f"{g} time torch eager / ORT")
                for g in GRAPH_STAGES
                if g in eager["stages"] and g in ort_seq["stages"]
            ]
        best_t, best_o = _best(rows, v, torch_backends), _best(rows, v, ("ort",))
        if best_t and best_o:
            out.append(
                _ratio_row(
                    "best ORT vs best torch",
                    v,
                    "frame_wall",
                    best_t,
                    best_o,
                    "frame wall time (1 / throughput) of the fastest torch configuration / the "
                    "fastest ORT configuration (> 1: ORT is faster)",
                )
            )
        bf16 = _find(rows, v, "torch-bf16", schedule="sequential")
        if ort_seq and bf16:
            out.append(
                _ratio_row(
                    "ORT vs torch bf16",
                    v,
                    "frame_latency",
                    bf16,
                    ort_seq,
                    "torch bf16+channels_last frame latency / ORT FP32 frame latency, both "
                    "sequential (> 1: ORT is faster)",
                )
            )
        for sched in ("concurrent", "pipelined"):
            other = _find(rows, v, "ort", "fp32", sched)
            if ort_seq and other:
                out.append(
                    _ratio_row(
                        f"{sched} vs sequential",
                        v,
                        "frame_wall",
                        ort_seq,
                        other,
                        f"ORT FP32 frame wall time sequential / {sched} (> 1: {sched} gives more "
                        f"frames per second)",
                    )
                )
                out.append(
                    _ratio_row(
                        f"{sched} vs sequential (latency)",
                        v,
                        "frame_latency",
                        ort_seq,
                        other,
                        f"ORT FP32 frame latency sequential / {sched}",
                    )
                )
        out += ladder_ratios(rows, v, eager, bf16)
    return out


def validated(row: dict) -> bool:
    """The row's graphs passed validation on its backend (only such rows count as speed-ups)."""
    return row.get("validation", {}).get("status") == "passed"


def ladder_ratios(rows: list[dict], v: str, eager: dict | None, bf16: dict | None) -> list[dict]:
    """Speed-ups of the validated rungs of variant v: each vs ORT fp32 on its schedule, the fastest vs
    the torch baselines (frame latency), and pipelined vs sequential of each backend's best."""
    mine = [r for r in rows if r["variant"] == v and validated(r) and r["frame_latency"]["n"] > 0]
    out = []
    for r in mine:
        ref = _find(rows, v, "ort", "fp32", r["schedule"])
        if ref and ref is not r:
            out.append(
                _ratio_row(
                    f"{r['backend']} {r['precision']} vs ORT fp32 ({r['schedule']})",
                    v,
                    "frame_latency",
                    ref,
                    r,
                    f"ORT fp32 frame latency / {r['label']} (> 1: the rung is faster)",
                )
            )
    fastest = min(mine, key=lambda r: r["frame_latency"]["p50"], default=None)
    for name, base in (("torch eager", eager), ("torch bf16", bf16)):
        if fastest and base:
            meaning = (
                f"{base['label']} frame latency / the fastest validated configuration's ({fastest['label']})"
            )
            out.append(_ratio_row(f"fastest validated vs {name}", v, "frame_latency", base, fastest, meaning))
    for b in dict.fromkeys(r["backend"] for r in mine):
        seq, pipe = _find(rows, v, b, "best", "sequential"), _find(rows, v, b, "best", "pipelined")
        if seq and pipe and validated(seq) and validated(pipe):
            meaning = (
                f"{b} best frame wall sequential / pipelined (> 1: pipelined gives more frames per second)"
            )
            out.append(_ratio_row(f"{b} best: pipelined vs sequential", v, "frame_wall", seq, pipe, meaning))
    return out


# --- markdown ---------------------------------------------------------------------------------------------


def _f(x: float, digits: int = 0) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:,.{digits}f}"


def _cell(st: dict | None, digits: int = 0) -> str:
    """p50 with the min-max of the repeat medians."""
    if not st or not st.get("n"):
        return "-"
    return f"{_f(st['p50'], digits)} ({_f(st['noise_min'], digits)}-{_f(st['noise_max'], digits)})"


def _pre_ms(row: dict) -> dict | None:
    """read + camera/radar preprocessing as one column (p50s added; noise of the largest part)."""
    parts = [
        row["stages"][s] for s in ("read", "camera_preprocess", "radar_preprocess") if s in row["stages"]
    ]
    if not parts:
        return None
    big = max(parts, key=lambda s: s["p50"])
    total = sum(p["p50"] for p in parts)
    return {
        "n": big["n"],
        "p50": total,
        "noise_min": total - big["p50"] + big["noise_min"],
        "noise_max": total - big["p50"] + big["noise_max"],
    }


def _acc_cell(acc: dict | None, key: str, digits: int = 3) -> str:
    if not acc or key not in acc:
        return "-"
    return _f(acc[key], digits)


def _ladder_line(c: dict, row: dict | None, miss: dict | None, eager: dict | None) -> str:
    """One configuration of the plan: its row, or why it was not timed."""
    head = f"| {c['variant']} | {c['backend']} | {c['precision']} | {c['schedule']} |"
    if row is None:
        status = (miss or {}).get("validation") or "error"
        why = (miss or {}).get("error", "not run")
        return f"{head} {status}: {why[:160]} | - | not timed | - | - | - | - | - | - |"
    val, acc = row["validation"], row.get("accuracy")
    speed = "-"
    if eager is not None and row["frame_latency"]["n"]:
        speed = f"{_f(eager['frame_latency']['p50'] / row['frame_latency']['p50'], 2)}x"
    return (
        f"{head} {val['status']} | {ran_as_text(row['ran_as'])} | {_cell(row['frame_latency'])} | "
        f"{_cell(row['frame_wall'])} | {speed} | {_acc_cell(acc, 'NDS')} | {_acc_cell(acc, 'mAP')} | "
        f"{_acc_cell(acc, 'AMOTA')} | {val['agreement']} |"
    )


def ladder_header(section: dict | None) -> list[str]:
    """Which scorer each accuracy column uses, on what."""
    if section is None:
        return ["Accuracy columns not measured (--no-accuracy)."]
    if not section["labelled"]:
        return [f"Accuracy columns empty: {section['note']}."]
    scorers = section["scorers"]
    lines = [
        f"NDS, mAP: {scorers['detection']}, on {section.get('samples', '?')} samples "
        f"({section.get('gt_boxes', '?')} GT boxes) of split {section['split']} of {section['recording']}."
    ]
    if "tracking" in scorers:
        lines.append(f"AMOTA: {scorers['tracking']}, on the same samples.")
    else:
        lines.append("AMOTA: tracking off (sparc-bench --track).")
    return lines


def ladder_table(doc: dict) -> list[str]:
    """Every planned configuration (settings.configurations, the declared order) with validation, what
    ran, frame latency, the speed-up over torch eager FP32 and the accuracy columns."""
    rows = {r["label"]: r for r in doc["rows"]}
    missing = {f["label"]: f for f in doc["failed"]}
    head = (
        "| variant | backend | precision | schedule | validation | ran as | frame latency p50 ms | "
        "frame wall p50 ms | vs torch eager | NDS | mAP | AMOTA | agreement with torch FP32 (export) |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for c in doc["settings"].get("configurations", []):
        row = rows.get(c["label"])
        eager = _find(doc["rows"], c["variant"], "torch-eager", schedule="sequential") or _find(
            doc["rows"], c["variant"], "torch-eager"
        )
        lines.append(_ladder_line(c, row, missing.get(c["label"]), eager))
    return lines


def latency_table(rows: list[dict]) -> list[str]:
    head = (
        "| variant | backend | precision | schedule | read + pre | camera backbone | radar encoder | "
        "fusion decoder | post + write | frame latency p50 | p90 | p99 | frame wall p50 | frames/s | "
        "peak RSS MB | n |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        post = [r["stages"][s]["p50"] for s in ("postprocess", "write") if s in r["stages"]]
        lat, fps = r["frame_latency"], r["throughput_fps"]
        lines.append(
            f"| {r['variant']} | {r['backend']} | {r['precision']} | {r['schedule']} | {_cell(_pre_ms(r))} | "
            + " | ".join(_cell(r["stages"].get(g)) for g in GRAPH_STAGES)
            + f" | {_f(sum(post), 0) if post else '-'} | {_cell(lat)} | {_f(lat['p90'])} | {_f(lat['p99'])} | "
            f"{_cell(r['frame_wall'])} | {_f(fps['mean'], 3)} ({_f(fps['noise_min'], 3)}-{_f(fps['noise_max'], 3)}) "
            f"| {_f(r['peak_rss_mb'])} | {r['frames_measured']} |"
        )
    return lines


def stage_table(rows: list[dict]) -> list[str]:
    lines = [
        "| configuration | stage | mean | p50 | p90 | p99 | max | repeat medians min-max | n |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        items = list(r["stages"].items()) + [(d, r[d]) for d in ("frame_latency", "frame_wall")]
        for name, st in items:
            lines.append(
                f"| {r['label']} | {name} | {_f(st['mean'], 1)} | {_f(st['p50'], 1)} | {_f(st['p90'], 1)} | "
                f"{_f(st['p99'], 1)} | {_f(st['max'], 1)} | {_f(st['noise_min'], 1)}-"
                f"{_f(st['noise_max'], 1)} | {st['n']} |"
            )
    return lines


def limit_table(rows: list[dict]) -> list[str]:
    lines = [
        "| configuration | graph | GFLOP | MB moved | FLOP/byte | p50 ms | achieved GFLOP/s | peak GFLOP/s | "
        "% of peak |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for g, lim in r["limit"].items():
            lines.append(
                f"| {r['label']} | {g} | {_f(lim['flops'] / 1e9, 1)} | {_f(lim['bytes_moved'] / 1e6)} | "
                f"{_f(lim['flops'] / max(lim['bytes_moved'], 1), 1)} | {_f(r['stages'][g]['p50'])} | "
                f"{_f(lim['achieved_gflops'], 1)} | {_f(lim['peak_gflops'], 0)} | "
                f"{_f(100 * lim['fraction_of_peak'], 1)} |"
            )
    return lines


def ratio_lines(rats: list[dict]) -> list[str]:
    lines = ["| variant | ratio | value (range) | numerator / denominator |", "|---|---|---|---|"]
    for r in rats:
        lines.append(
            f"| {r['variant']} | {r['name']} ({r['metric']}) | {_f(r['value'], 2)}x "
            f"({_f(r['low'], 2)}-{_f(r['high'], 2)}) | {r['numerator']} / {r['denominator']} |"
        )
    return lines


def scaling_lines(sc: dict) -> list[str]:
    lines = [
        f"Variant {sc['variant']}, ONNX Runtime FP32, sequential thread budget, {sc['rounds']} interleaved "
        f"rounds; {sc['note']}.",
        "",
    ]
    for axis, data in sc["axes"].items():
        graphs = list(data["exponents"])
        lines.append(f"| {axis} | " + " | ".join(f"{g} p50 ms (range) | {g} GFLOP" for g in graphs) + " |")
        lines.append("|---|" + "---|---|" * len(graphs))
        for row in data["rows"]:
            cells = []
            for g in graphs:
                st = row["graphs"].get(g, {})
                cells += [_cell(st) if "p50" in st else "-", _f(st.get("flops", math.nan) / 1e9, 2)]
            lines.append(f"| {row['size']} | " + " | ".join(cells) + " |")
        exps = "; ".join(
            f"{g}: latency ~ {axis}^{_f(e['latency'], 2)} (between neighbouring sizes: "
            f"{', '.join(_f(x, 2) for x in e['latency_local'])}), FLOPs ~ {axis}^{_f(e['flops'], 2)}, "
            f"bytes ~ {axis}^{_f(e['bytes_moved'], 2)}"
            for g, e in data["exponents"].items()
        )
        lines += ["", f"Fitted growth exponents ({axis}): {exps}.", ""]
    return lines


def markdown(doc: dict) -> str:
    m = doc["meta"]
    mach, s = m["machine"], doc["settings"]
    loads = [x for r in doc["rows"] for x in r.get("load_average_1min", [])]
    peaks = ", ".join(
        f"{p['engine']} {p['precision']} {p['device']} {_f(p['gflops'])} GFLOP/s (n={p['n']})"
        for p in doc["peaks"]
    )
    out = [
        "# SpaRC latency breakdown (sparc-bench)",
        "",
        f"- command: `{m['command']}`",
        f"- date: {m['date']}; git commit {m['git']['commit'][:12]}"
        + (
            f" (uncommitted changes in {len(m['git']['dirty_files'])} files)"
            if m["git"]["dirty_files"]
            else ""
        ),
        f"- machine: {mach['cpu']['model']}, {mach['cores']} cores, {mach.get('memory_gb')} GB; "
        f"flags: {' '.join(mach['cpu']['key_flags'])}",
        f"- load average before / after: {m['load_average_before']} / {m['load_average_after']}"
        + (f"; 1-minute load after each repeat: {_f(min(loads), 2)}-{_f(max(loads), 2)}" if loads else ""),
        "- versions: " + ", ".join(f"{k} {v}" for k, v in m["versions"].items()),
        f"- frames: {s['frames']} per repeat of scene-0001 of a generated recording, first {s['warmup']} "
        f"of each repeat not measured, {s['repeats']} interleaved repeats; each configuration in its own process",
        f"- matmul peak: {peaks}",
        f"- GPU: {doc['gpu']['note']}",
        "",
    ]
    for v, e in doc["exports"].items():
        out.append(
            f"- export {v}: {e['mode']}, precisions {', '.join(e['precisions'])}"
            + (f"; failed validation: {', '.join(e['failed'])}" if e.get("failed") else "")
            + (f"; {'; '.join(e['notes'])}" if e["notes"] else "")
        )
    out += [
        "",
        "## Precision ladder",
        "",
        "Every configuration of the run, in the order benchmarks/matrix.py declares them. validation: "
        "passed (the rung's graphs passed the export's validation on that backend), not validated "
        "(timed, never counted as a speed-up), failed / not exported (not timed). best: per graph the "
        "fastest precision that passed (ran as). vs torch eager: torch eager FP32 frame latency / the "
        "row's. Agreement: the export's detection-level check of the ONNX Runtime chain against torch "
        "FP32 (OpenVINO: per-graph tensor checks only).",
        "",
        *ladder_header(doc.get("accuracy")),
        "",
    ]
    out += ladder_table(doc)
    out += [
        "",
        "## Per-stage latency",
        "",
        "Milliseconds, p50 over all measured frames with the min-max of the per-repeat medians in brackets. "
        "Frame latency: first stage start to last stage end of a frame; frame wall: the time a frame costs "
        "the run (1 / throughput), shorter than the latency when stages overlap.",
        "",
    ]
    out += latency_table(doc["rows"])
    if doc["failed"]:
        out += ["", "Not measured:", ""] + [
            f"- {f['label']}{' (skipped)' if f.get('skipped') else ''}: {f['error']}" for f in doc["failed"]
        ]
    out += [
        "",
        "## Ratios",
        "",
        "Each ratio divides the slower side's p50 by the faster side's; the range "
        "divides the extreme repeat medians.",
        "",
    ] + ratio_lines(doc["ratios"])
    out += [
        "",
        "## The limit: FLOPs, bytes and fraction of peak",
        "",
        "FLOPs and bytes moved (unfused upper bound) are counted from the ONNX graphs (a multiply-add is 2 "
        "FLOPs); achieved GFLOP/s = FLOPs / p50; the peak is the best matrix multiply of the same engine and "
        "precision on this machine.",
        "",
    ] + limit_table(doc["rows"])
    if doc.get("scaling"):
        out += ["", "## Scaling with radar points and queries", ""] + scaling_lines(doc["scaling"])
    out += ["", "## All statistics", ""] + stage_table(doc["rows"])
    return "\n".join(out) + "\n"
