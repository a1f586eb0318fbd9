"""The benchmark's markdown report of a results document (schema.py: the JSON; ratios.py: its ratios).

The precision ladder first (every planned configuration in the declared order, with its validation, what
each graph ran in, frame latency, the ratios to torch eager FP32 and to the best torch configuration, the
frame's x floor and the accuracy columns), then the per-stage latency, ratios, the limit (FLOPs, fraction
of peak, each graph's floor and x floor), the frame floors, torch.compile (compile time and the check
against eager), scaling and every statistic.
"""

from __future__ import annotations

import math

from sparc.benchmarks.floor import PRE_STAGES
from sparc.benchmarks.ladder import ran_as_text
from sparc.benchmarks.matrix import TORCH_BACKENDS
from sparc.benchmarks.ratios import find_row, ratios
from sparc.benchmarks.schema import SCHEMA_ID, check_schema
from sparc.benchmarks.stats import GRAPH_STAGES
from sparc.spec import BUCKET_GRAPHS

# The results document's schema id, checker and ratios are importable from the report module too.
__all__ = ["SCHEMA_ID", "check_schema", "ladder_table", "markdown", "ratios"]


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
    parts = [row["stages"][s] for s in PRE_STAGES if s in row["stages"]]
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


def _speedup(base: dict | None, row: dict) -> str:
    """base's frame latency p50 / the row's, as "N.NNx" ("-" without either)."""
    if base is None or not row["frame_latency"]["n"]:
        return "-"
    return f"{_f(base['frame_latency']['p50'] / row['frame_latency']['p50'], 2)}x"


def _x_floor(row: dict) -> str:
    ff = row.get("frame_floor")
    return f"{_f(ff['x_floor'], 2)}x" if ff else "-"


def _ladder_line(
    c: dict, row: dict | None, miss: dict | None, eager: dict | None, best_torch: dict | None
) -> str:
    """One configuration of the plan: its row, or why it was not timed."""
    head = f"| {c['variant']} | {c['backend']} | {c['precision']} | {c['schedule']} |"
    if row is None:
        status = (miss or {}).get("validation") or "error"
        why = (miss or {}).get("error", "not run")
        return f"{head} {status}: {why[:160]} | - | not timed | - | - | - | - | - | - | - | - |"
    val, acc = row["validation"], row.get("accuracy")
    return (
        f"{head} {val['status']} | {ran_as_text(row['ran_as'])} | {_cell(row['frame_latency'])} | "
        f"{_cell(row['frame_wall'])} | {_speedup(eager, row)} | {_speedup(best_torch, row)} | "
        f"{_x_floor(row)} | {_acc_cell(acc, 'NDS')} | {_acc_cell(acc, 'mAP')} | "
        f"{_acc_cell(acc, 'AMOTA')} | {val['agreement']} |"
    )


def best_torch_row(rows: list[dict], variant: str) -> dict | None:
    """The torch configuration of `variant` with the shortest frame latency p50."""
    mine = [r for r in rows if r["variant"] == variant and r["backend"] in TORCH_BACKENDS]
    return min(
        (r for r in mine if r["frame_latency"]["n"]), key=lambda r: r["frame_latency"]["p50"], default=None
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
        "frame wall p50 ms | vs torch eager | vs best torch | x floor | NDS | mAP | AMOTA | "
        "agreement with torch FP32 (export) |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for c in doc["settings"].get("configurations", []):
        row = rows.get(c["label"])
        eager = find_row(doc["rows"], c["variant"], "torch-eager", schedule="sequential") or find_row(
            doc["rows"], c["variant"], "torch-eager"
        )
        best = best_torch_row(doc["rows"], c["variant"])
        lines.append(_ladder_line(c, row, missing.get(c["label"]), eager, best))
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
        "| configuration | graph | radar slots: frames | GFLOP | MB moved (unfused) | MB min | p50 ms | "
        "achieved GFLOP/s | peak GFLOP/s | % of peak | compute floor ms | memory floor ms | floor ms | "
        "x floor | unfused traffic ms |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        slots = ", ".join(f"{n}: {k}" for n, k in r.get("radar_slots", {}).items()) or "full size"
        for g, lim in r["limit"].items():
            lines.append(
                f"| {r['label']} | {g} | {slots if g in BUCKET_GRAPHS else '-'} | {_f(lim['flops'] / 1e9, 1)} | {_f(lim['bytes_moved'] / 1e6)} | "
                f"{_f(lim['bytes_min'] / 1e6)} | {_f(r['stages'][g]['p50'])} | "
                f"{_f(lim['achieved_gflops'], 1)} | {_f(lim['peak_gflops'], 0)} | "
                f"{_f(100 * lim['fraction_of_peak'], 1)} | {_f(lim['compute_floor_ms'], 1)} | "
                f"{_f(lim['memory_floor_ms'], 1)} | {_f(lim['floor_ms'], 1)} ({lim['bound']}) | "
                f"{_f(lim['x_floor'], 2)}x | {_f(lim['unfused_memory_ms'], 1)} |"
            )
    return lines


def frame_floor_table(rows: list[dict]) -> list[str]:
    lines = [
        "| configuration | graphs' floors ms | read + pre ms (measured) | frame floor ms | frame latency "
        "p50 ms | x floor | frame wall p50 ms | x floor (wall) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ff = r["frame_floor"]
        lines.append(
            f"| {r['label']} | {_f(ff['graphs_floor_ms'], 1)} | {_f(ff['preprocess_ms'], 1)} | "
            f"{_f(ff['floor_ms'], 1)} | {_f(r['frame_latency']['p50'])} | {_f(ff['x_floor'], 2)}x | "
            f"{_f(r['frame_wall']['p50'])} | {_f(ff['x_floor_wall'], 2)}x |"
        )
    return lines


def compile_table(rows: list[dict]) -> list[str]:
    """Per torch.compile row and graph: compile time, p50 and the check against torch eager FP32."""
    lines = [
        "| configuration | graph | compile s (first calls) | p50 ms | max abs vs eager FP32 | cosine | "
        "worst output |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        comp = r.get("compile")
        for g in GRAPH_STAGES if comp else ():
            chk = comp["check"].get(g, {})
            lines.append(
                f"| {r['label']} | {g} | {_f(comp['by_graph'].get(g), 1)} | {_cell(r['stages'].get(g))} | "
                f"{chk.get('max_abs', math.nan):.3g} | {chk.get('cosine', math.nan):.6f} | "
                f"{chk.get('worst', '-')} |"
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
        f"{p['engine']} {p['precision']} {p['device']} {p.get('op', 'MatMul')} {_f(p['gflops'])} GFLOP/s "
        + (
            f"(n={p['n']})"
            if p.get("op", "MatMul") == "MatMul"
            else f"(3x3, {max(p['by_size'], key=p['by_size'].get, default='')})"
        )
        for p in doc["peaks"]
    )
    cpu, bw = mach["cpu"], doc["bandwidth"]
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
        f"- CPU class: {cpu['class']} (native beyond fp32: {', '.join(cpu['native']) or 'none'})",
        f"- peaks (MatMul; 3x3 Conv, for a graph's Conv FLOPs): {peaks}",
        f"- memory bandwidth: {_f(bw['gbytes_s'], 1)} GB/s ({bw['method']}; {bw['threads']} threads, "
        f"{_f(bw['array_mb'])} MB arrays against a {_f(bw['cache_mb'])} MB last-level cache, best of "
        f"{bw['repeats']} passes: {', '.join(_f(x, 1) for x in bw['by_repeat'])})",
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
        "FLOPs), the radar encoder's and decoder's at the radar slots each measured frame ran at (its radar "
        "bucket; averaged over the frames; radar slots: frames per slot count); achieved GFLOP/s = FLOPs / p50; the peak is the best matrix multiply of the same engine and "
        "precision on this machine, mixed with its 3x3 Conv's rate for the graph's Conv FLOPs (FLOPs over "
        "the time each part takes at its own peak). Floor = max(compute floor: FLOPs / peak, memory floor: MB min / the "
        "triad bandwidth), where MB min is the graph's inputs, outputs and weights once (no implementation "
        "moves less); x floor = p50 / floor. Unfused traffic: MB moved (every node's inputs and outputs) at "
        "the triad bandwidth.",
        "",
    ] + limit_table(doc["rows"])
    out += [
        "",
        "## The frame against its floor",
        "",
        "Frame floor = the sum of the graphs' floors (at the precisions they ran in) + the measured read "
        "and preprocessing p50 (postprocessing and writing are not in it).",
        "",
    ] + frame_floor_table(doc["rows"])
    if any("compile" in r for r in doc["rows"]):
        out += [
            "",
            "## torch.compile",
            "",
            "Compile time: the first call of each stage (and radar bucket), made before the timed repeats "
            "and not in their times. The check runs torch eager FP32 on the same first-call inputs.",
            "",
        ] + compile_table(doc["rows"])
    if doc.get("scaling"):
        out += ["", "## Scaling with radar points and queries", ""] + scaling_lines(doc["scaling"])
    out += ["", "## All statistics", ""] + stage_table(doc["rows"])
    return "\n".join(out) + "\n"
