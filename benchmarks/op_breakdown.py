"""Where a graph's time goes on ONNX Runtime, per operator type and precision (ORT's profiler).

    python -m sparc.benchmarks.op_breakdown EXPORT_DIR --graph fusion_decoder --precisions fp32 int8

Each precision's full-size graph runs on the export's stored check frame (`Manifest.check_data`: the
inputs the export validated that graph on) with the runtime's session set-up (kernels, threads); the
profiler's kernel times are summed per operator type over `--runs` runs after one untimed run and
divided by the runs. The precisions are profiled one after another in one process, so their ratio is
what to compare; the profiler's own overhead is in every figure alike. Writes
`<out>/op_breakdown_<graph>.json` and `.md` (default out: benchmarks/results/<cpu-class>-<cores>core).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sparc.benchmarks.cpu_class import classify, results_folder
from sparc.benchmarks.meta import cpu_info
from sparc.runtime.engine.execution import cpu_cores

RESULTS = Path(__file__).parent / "results"
TOP_OPS = 12  # operator types listed per precision in the report (the rest summed as "other")
QDQ_OPS = ("QuantizeLinear", "DequantizeLinear", "DynamicQuantizeLinear")  # INT8's conversions, not compute


@dataclass
class OpTimes:
    """One graph's profile: ms per run and nodes run per operator type, and the run's total."""

    ms: dict[str, float]
    nodes: dict[str, int]

    @property
    def total_ms(self) -> float:
        return sum(self.ms.values())


def check_feeds(manifest, graph: str) -> dict[str, np.ndarray]:
    """The export's stored check inputs of `graph` (ManifestError when it stores none)."""
    from sparc.runtime.engine.backends.openvino_check import load_check_frame
    from sparc.runtime.engine.manifest import ManifestError

    stored = manifest.check_data(graph)
    if stored is None:
        raise ManifestError(f"{manifest.path} stores no check frame for {graph}; re-export with sparc-export")
    return load_check_frame(stored[0])[0]


def profile_ops(model_path: str, feeds: dict, runs: int, threads: int, ops=()) -> OpTimes:
    """Per operator type, the mean kernel ms per run of `model_path` on `feeds` (ORT CPU profiler)."""
    import onnxruntime as ort

    from sparc.runtime.engine.backends import custom_ops
    from sparc.runtime.engine.backends.ort_sessions import session_options

    so = session_options(custom_ops.choose(ops, ["CPUExecutionProvider"]), intra_op_threads=threads)
    with tempfile.TemporaryDirectory(prefix="sparc-prof-") as tmp:
        so.enable_profiling = True
        so.profile_file_prefix = os.path.join(tmp, "run")
        session = ort.InferenceSession(model_path, so, providers=["CPUExecutionProvider"])
        names = {i.name for i in session.get_inputs()}
        f = {k: v for k, v in feeds.items() if k in names}
        session.run(None, f)  # untimed: first-run allocations
        for _ in range(runs):
            session.run(None, f)
        events = json.loads(Path(session.end_profiling()).read_text())
    return _sum_kernels(events, runs)


def _sum_kernels(events: list[dict], runs: int) -> OpTimes:
    """OpTimes of the timed runs' node events (the first run's are the untimed one's: dropped)."""
    kernels = [e for e in events if e.get("cat") == "Node" and e.get("name", "").endswith("_kernel_time")]
    per_run = len(kernels) // (runs + 1)
    ms, nodes = Counter(), Counter()
    for e in kernels[per_run:]:
        op = e["args"]["op_name"]
        ms[op] += e["dur"] / 1e3 / runs  # profiler durations are microseconds
        nodes[op] += 1
    return OpTimes(dict(ms), {k: v // runs for k, v in nodes.items()})


def breakdown(export_dir: str, graph: str, precisions: list[str], runs: int, threads: int) -> dict:
    """{"graph", "runs", "threads", "cpu", "precisions": {p: {"total_ms", "ops": {op: {"ms", "nodes"}}}}}."""
    from sparc.runtime.engine.backends import custom_ops
    from sparc.runtime.engine.manifest import Manifest

    manifest = Manifest.load(export_dir)
    feeds, ops = check_feeds(manifest, graph), custom_ops.manifest_ops(manifest)
    out = {"graph": graph, "runs": runs, "threads": threads, "cpu": cpu_info(), "precisions": {}}
    for p in precisions:
        t = profile_ops(str(manifest.graph_path(graph, p)), feeds, runs, threads, ops)
        ops_ms = {
            op: {"ms": round(ms, 2), "nodes": t.nodes[op]}
            for op, ms in sorted(t.ms.items(), key=lambda x: -x[1])
        }
        out["precisions"][p] = {"total_ms": round(t.total_ms, 1), "ops": ops_ms}
    return out


def format_breakdown(result: dict) -> str:
    """Markdown: the totals' verdict first, then the leading operator types per precision."""
    per = result["precisions"]
    first = next(iter(per))
    totals = ", ".join(
        f"{p} {r['total_ms']:.0f} ms ({r['total_ms'] / per[first]['total_ms']:.2f}x)" for p, r in per.items()
    )
    lines = [
        f"# ONNX Runtime operator time: {result['graph']}",
        "",
        f"**{totals}** (kernel time per run, {result['runs']} runs, {result['threads']} threads, "
        f"{result['cpu']['model']}, class {result['cpu']['class']})",
        "",
    ]
    qdq = {p: sum(v["ms"] for op, v in r["ops"].items() if op in QDQ_OPS) for p, r in per.items()}
    if any(qdq.values()):
        lines += ["Quantise/dequantise: " + ", ".join(f"{p} {ms:.0f} ms" for p, ms in qdq.items() if ms), ""]
    for p, r in per.items():
        lines += [f"## {p}", "", "| operator | ms | nodes | share |", "|---|---|---|---|"]
        items = list(r["ops"].items())
        for op, v in items[:TOP_OPS]:
            lines.append(f"| {op} | {v['ms']:.1f} | {v['nodes']} | {v['ms'] / r['total_ms']:.0%} |")
        rest = sum(v["ms"] for _, v in items[TOP_OPS:])
        if rest:
            lines.append(
                f"| other ({len(items) - TOP_OPS} types) | {rest:.1f} | | {rest / r['total_ms']:.0%} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("export_dir")
    parser.add_argument("--graph", default="fusion_decoder")
    parser.add_argument("--precisions", nargs="+", default=["fp32", "int8"])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("-o", "--out", default=None, help="folder (default benchmarks/results/<cpu class>)")
    a = parser.parse_args(argv)
    result = breakdown(a.export_dir, a.graph, a.precisions, a.runs, a.threads)
    cpu = result["cpu"]
    out = Path(a.out or RESULTS / results_folder(classify(cpu["flags"]), cpu_cores()))
    out.mkdir(parents=True, exist_ok=True)
    result["cpu"] = {k: v for k, v in cpu.items() if k != "flags"}
    (out / f"op_breakdown_{a.graph}.json").write_text(json.dumps(result, indent=1) + "\n")
    text = format_breakdown(result)
    (out / f"op_breakdown_{a.graph}.md").write_text(text + "\n")
    print(text.split("\n\n")[1])
    print(f"wrote {out / f'op_breakdown_{a.graph}.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
