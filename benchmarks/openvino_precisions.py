"""One graph on OpenVINO in each precision form, interleaved in one process, on the export's check frame.

    python -m sparc.benchmarks.openvino_precisions EXPORT_DIR --graph fusion_decoder --rounds 8

Rows (FORMS): OpenVINO f32; OpenVINO bf16 as the runtime compiles it (`openvino_graph.compile_graph`:
the radar encoder's and decoder's weight GEMMs only, the camera backbone under the hint); the bf16
hint on the whole graph (the form that fails validation on the decoder); ONNX Runtime FP32. Each row
gives min / p25 / median ms over the rounds and, per output, the largest difference from OpenVINO f32
on the same inputs (rows of ranked outputs are compared in place: a diagnostic, not a verdict; the
export's validation judges). bf16 means something only where it is native (`base.native_bf16`):
elsewhere OpenVINO computes it in f32 and the rows repeat f32's.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field

import numpy as np

FORMS = ("openvino f32", "openvino bf16", "openvino bf16 hint, whole graph", "ort fp32")


@dataclass
class Row:
    form: str
    ms: list[float] = field(default_factory=list)
    diff: dict[str, float] = field(default_factory=dict)  # output: max abs difference from openvino f32

    def line(self) -> str:
        v = np.asarray(self.ms)
        diffs = ", ".join(f"{k} {d:.4g}" for k, d in self.diff.items())
        times = f"{v.min():7.1f} / {np.percentile(v, 25):7.1f} / {np.median(v):7.1f} ms"
        return f"{self.form:32s} {times}  {diffs}"


def _runners(path: str, graph: str, threads: int) -> dict:
    """{form: run(feeds) -> {output: array}} for every FORMS entry."""
    from sparc.runtime.engine.backends.openvino_graph import (
        compile_config,
        compile_graph,
        import_openvino,
        infer,
        read_graph,
    )

    core = import_openvino().Core()
    hint = {**compile_config("fp32", threads, graph), "INFERENCE_PRECISION_HINT": "bf16"}
    compiled = {
        FORMS[0]: compile_graph(core, path, graph, "fp32", threads),
        FORMS[1]: compile_graph(core, path, graph, "bf16", threads),
        FORMS[2]: core.compile_model(read_graph(core, path), "CPU", hint),
    }

    def ov_runner(c):
        request, inputs = c.create_infer_request(), [i.get_any_name() for i in c.inputs]
        names = [o.get_any_name() for o in c.outputs]

        def run(feeds):
            infer(request, {n: feeds[n] for n in inputs})
            return {n: np.array(request.get_tensor(n).data, copy=True) for n in names}

        return run

    runners = {form: ov_runner(c) for form, c in compiled.items()}
    runners[FORMS[3]] = _ort_runner(path, threads)
    return runners


def _ort_runner(path: str, threads: int):
    import onnxruntime as ort

    from sparc.runtime.engine.backends import custom_ops
    from sparc.runtime.engine.backends.ort_sessions import session_options

    so = session_options(custom_ops.choose((), ["CPUExecutionProvider"]), intra_op_threads=threads)
    session = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    inputs, names = [i.name for i in session.get_inputs()], [o.name for o in session.get_outputs()]
    return lambda feeds: dict(zip(names, session.run(None, {n: feeds[n] for n in inputs})))


def compare(export_dir: str, graph: str, rounds: int, threads: int = 2) -> list[Row]:
    """FORMS rows of `graph` in EXPORT_DIR on its stored check frame (`measure`)."""
    from sparc.benchmarks.op_breakdown import check_feeds
    from sparc.runtime.engine.manifest import Manifest

    manifest = Manifest.load(export_dir)
    path = str(manifest.graph_path(graph, "fp32"))
    return measure(path, graph, check_feeds(manifest, graph), rounds, threads)


def measure(path: str, graph: str, feeds: dict, rounds: int, threads: int = 2) -> list[Row]:
    """FORMS rows of the FP32 ONNX file `path` (compiled as `graph`) on `feeds`: `rounds` timed
    rounds after one untimed, the forms interleaved within each round."""
    runners = _runners(path, graph, threads)
    rows, outs = {form: Row(form) for form in FORMS}, {}
    for r in range(rounds + 1):
        for form, run in runners.items():
            start = time.perf_counter()
            outs[form] = run(feeds)
            if r:
                rows[form].ms.append((time.perf_counter() - start) * 1e3)
    ref = outs[FORMS[0]]
    for form, row in rows.items():
        row.diff = {
            n: float(np.abs(outs[form][n].astype(np.float64) - v.astype(np.float64)).max())
            for n, v in ref.items()
            if v.dtype.kind == "f" and n in outs[form]
        }
    return list(rows.values())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("export_dir")
    ap.add_argument("--graph", default="fusion_decoder")
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    from sparc.runtime.engine.backends.base import native_bf16

    if not native_bf16():
        print("note: this CPU has no native bf16 (AVX512-BF16 or AMX): the bf16 rows are f32 in disguise")
    print(
        f"{args.graph}, {args.rounds} rounds, {args.threads} threads: min / p25 / median, max abs diff vs f32"
    )
    for row in compare(args.export_dir, args.graph, args.rounds, args.threads):
        print(row.line())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
