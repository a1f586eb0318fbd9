"""The README's performance table, generated from a committed benchmark run.

`perf_table(cpu_class)` reads `benchmarks/results/<cpu_class>/results.json` (a schema of
`schema.READABLE`; sparc-bench names a run's folder `<cpu-class>-<cores>core`, older runs are named after
the machine) and returns a markdown caption naming the CPU class and the machine, and one row per timed
configuration: what each graph ran in, the per-graph and frame latency p50, throughput, the ratio to
torch eager FP32, the frame's x floor (runs that measured floors) and the accuracy columns;
configurations that were not timed are listed after it.
README.md holds this text between the `MARKERS`; tests/benchmarks/test_readme_table.py checks that it is
the generated one, so the README cannot drift from the committed results.

    python -m sparc.benchmarks.readme_table [CPU_CLASS]    # prints the block for README.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sparc.benchmarks.errors import BenchmarkError
from sparc.benchmarks.ladder import ran_as_text
from sparc.benchmarks.schema import READABLE
from sparc.benchmarks.stats import GRAPH_STAGES

RESULTS = Path(__file__).resolve().parent / "results"
README_CPU_CLASS = "avx512-bf16-vnni-2core"  # the run the README shows
MARKERS = ("<!-- perf-table:start -->", "<!-- perf-table:end -->")
BACKEND_NAMES = {
    "ort": "ORT",
    "openvino": "OpenVINO",
    "torch-eager": "torch eager",
    "torch-bf16": "torch bf16 + channels_last",
    "torch-fp16": "torch fp16",
    "torch-compile": "torch.compile",
    "torch-compile-bf16": "torch.compile bf16 + channels_last",
}
# CPU flags the caption names: what decides whether bf16 and int8 have native kernels.
CAPTION_FLAGS = {"avx512f": "AVX-512", "avx512_bf16": "AVX512-BF16", "avx512_vnni": "AVX512-VNNI"}
HEADER = (
    "| configuration | ran as | camera backbone | radar encoder | fusion decoder | frame latency "
    "| frames/s | latency vs torch eager | NDS | mAP | AMOTA | peak RSS MB |"
)
FLOOR_COLUMN = "frame x floor"  # after "latency vs torch eager", in runs that measured floors


class ReadmeTableError(BenchmarkError, ValueError):
    """No committed results for a CPU class, or a README without the table's markers."""


def load_results(cpu_class: str, root: Path = RESULTS) -> dict:
    """The results document of `root/<cpu_class>/results.json`; ReadmeTableError naming the classes
    that exist when there is none, or when it is not a sparc-bench document."""
    path = root / cpu_class / "results.json"
    if not path.is_file():
        known = sorted(p.parent.name for p in root.glob("*/results.json"))
        raise ReadmeTableError(f"{path} does not exist: use a CPU class of {known}")
    doc = json.loads(path.read_text(encoding="utf-8"))
    if doc.get("schema") not in READABLE:
        raise ReadmeTableError(
            f"{path}: schema {doc.get('schema')!r}, not one of {READABLE} (a sparc-bench run)"
        )
    return doc


def caption(cpu_class: str, doc: dict) -> str:
    """One line: the CPU class, the machine, the run's commit and date, and what was measured."""
    meta, settings = doc["meta"], doc["settings"]
    mach = meta["machine"]
    flags = set(mach["cpu"].get("key_flags", []))
    named = [label for flag, label in CAPTION_FLAGS.items() if flag in flags]
    amx = "AMX" if any(f.startswith("amx") for f in flags) else "no AMX"
    return (
        f"**`{cpu_class}`** (`benchmarks/results/{cpu_class}/`): {mach['cpu']['model']}, {mach['cores']} cores "
        f"({', '.join([*named, amx])}){_limits(doc)}, variants {', '.join(settings['variants'])}, git "
        f"{meta['git']['commit'][:12]} of {meta['date'][:10]}; {settings['recording']}; p50 ms over "
        f"{settings['repeats']} interleaved repeats of {settings['frames']} frames ({settings['warmup']} "
        f"warm-up each), each configuration in its own process."
    )


def _limits(doc: dict) -> str:
    """ "; CPU class C, triad B GB/s" for runs that measured them (schema 2), else ""."""
    cls, bw = doc["meta"]["machine"]["cpu"].get("class"), doc.get("bandwidth")
    return f"; CPU class {cls}, triad {bw['gbytes_s']:.1f} GB/s" if cls and bw else ""


def has_floors(doc: dict) -> bool:
    """Whether the run measured each frame's floor (schema 2); older runs get no x-floor column."""
    return any("frame_floor" in r for r in doc["rows"])


def header(floors: bool) -> str:
    """HEADER, with FLOOR_COLUMN after the torch-eager ratio when the run measured floors."""
    if not floors:
        return HEADER
    return HEADER.replace("| latency vs torch eager |", f"| latency vs torch eager | {FLOOR_COLUMN} |")


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:,.0f}"


def _metric(accuracy: dict | None, key: str) -> str:
    value = (accuracy or {}).get(key)
    return "-" if value is None else f"{value:.3f}"


def _configuration(row: dict, variants: int) -> str:
    backend = BACKEND_NAMES.get(row["backend"], row["backend"])
    prec = "" if row["precision"] in backend else f" {row['precision']}"  # torch bf16: said once
    name = f"{backend}{prec} {row['schedule']}"
    return f"{row['variant']} {name}" if variants > 1 else name


def _reference(rows: list[dict], variant: str) -> float | None:
    """Torch eager FP32 sequential frame latency p50 of a variant (the ratio's numerator), if timed."""
    for r in rows:
        if (r["variant"], r["backend"], r["schedule"]) == (variant, "torch-eager", "sequential"):
            return r["frame_latency"]["p50"]
    return None


def table_row(row: dict, reference: float | None, variants: int, floors: bool = False) -> str:
    """One configuration's markdown row (with the frame's x floor when `floors`)."""
    stages, latency = row["stages"], row["frame_latency"]["p50"]
    graphs = [_ms(stages.get(g, {}).get("p50")) for g in GRAPH_STAGES]
    ratio = "-" if reference is None else f"{reference / latency:.2f}x"
    cells = [
        _configuration(row, variants),
        ran_as_text(row["ran_as"]) if row.get("ran_as") else "-",
        *graphs,
        _ms(latency),
        f"{row['throughput_fps']['mean']:.2f}",
        ratio,
        *([f"{row['frame_floor']['x_floor']:.2f}x"] if floors else []),
        *(_metric(row.get("accuracy"), k) for k in ("NDS", "mAP", "AMOTA")),
        _ms(row.get("peak_rss_mb")),
    ]
    return "| " + " | ".join(cells) + " |"


def perf_table(cpu_class: str = README_CPU_CLASS, root: Path = RESULTS) -> str:
    """The caption, the table and the configurations not timed, as the README holds them."""
    doc = load_results(cpu_class, root)
    rows, variants, floors = doc["rows"], len(doc["settings"]["variants"]), has_floors(doc)
    head = header(floors)
    lines = [caption(cpu_class, doc), "", head, "|" + "---|" * head.count(" | ") + "---|"]
    lines += [table_row(r, _reference(rows, r["variant"]), variants, floors) for r in rows]
    failed = [f"{f['label']} ({f.get('validation') or 'not run'})" for f in doc.get("failed", [])]
    if failed:
        lines += ["", f"Not timed: {'; '.join(failed)}."]
    return "\n".join(lines)


def readme_block(readme_text: str) -> str:
    """The text between the README's perf-table markers (without the marker lines)."""
    start, end = MARKERS
    if start not in readme_text or end not in readme_text:
        raise ReadmeTableError(f"the README lacks the markers {start} / {end} around its performance table")
    return readme_text.split(start, 1)[1].split(end, 1)[0].strip("\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m sparc.benchmarks.readme_table",
        description="Print the README's performance table from benchmarks/results/CPU_CLASS/results.json.",
    )
    p.add_argument("cpu_class", nargs="?", default=README_CPU_CLASS, help="a folder of benchmarks/results")
    args = p.parse_args(argv)
    try:
        print(perf_table(args.cpu_class))
    except ReadmeTableError as e:
        print(f"readme_table: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
