"""`--backend openvino`: the export's FP32 ONNX graphs compiled by OpenVINO for the CPU (torch-free).

- Reading: OpenVINO's ONNX frontend does not convert `sparc`-domain nodes, even with their model-local
  functions, so a graph that has them is inlined at load (`onnx.inliner.inline_selected_functions`: the
  functions' bodies are the standard decompositions of sparc/export/ops.py, the same that `--ops
  standard` writes) and handed over as bytes. `sparc::GroupedBagSum` (perspective aggregation's
  sample-and-sum) is not inlined: a frontend conversion extension maps it to OpenVINO's
  EmbeddingBagPackedSum (measured at tiny's shapes: 10 ms per decoder layer, vs 42 ms for its
  Gather + MatMul body), or, when the native kernels are built for this machine (`native/`: a C++
  extension library, built on first use), as that library's own operation; `describe()` and the
  latency report's title say which ran and why. Inlining at load rather than writing standard-op copies:
  onnx is already a runtime dependency, every existing export works unchanged, and the export keeps
  one file (and one hash) per graph.
- Precision per graph: "fp32" (`INFERENCE_PRECISION_HINT` f32) or "bf16" (of the FP32 graph, real
  bf16 arithmetic on AVX512-BF16 or AMX: the bf16 hint for the camera backbone; for the radar encoder
  and decoder only their weight GEMMs, geometry and attention in f32, `openvino_precision.py`).
  "best" runs, per graph, the fastest (runner, precision) that passed validation, OpenVINO's
  (`sparc-export --backends openvino`) and ONNX Runtime's alike (`choice.py`): a graph ONNX Runtime
  runs faster runs there, within this backend. A graph that failed
  on OpenVINO in every precision runs in ONNX Runtime (FP32) too; `describe()` and the latency
  report's title say which graph ran where, and why. Never silent.
- Checked on this CPU: the export's verdict was made on the export machine, and OpenVINO compiles for
  the CPU it loads on, so each full-size graph planned on OpenVINO runs the export's stored check frame
  at load and is compared column by column with its torch FP32 reference (`openvino_check.py`; the
  verdict cached per CPU, OpenVINO version, graph and precision). A graph that disagrees runs in ONNX
  Runtime FP32 (its radar buckets too), the reason in `describe()` and the latency report's title. An
  export without check frames (older ones) is run unchecked, and `describe()` says so.
- Threads: `INFERENCE_NUM_THREADS` per compiled model from the runtime's ThreadBudget, one stream,
  the latency hint, so the camera and radar branches still overlap under concurrent/pipelined. Every
  inference runs on its compiled model's stream thread (`openvino_graph.infer`), in that graph's own
  subnormal mode: on the calling thread it would run in the mode the last compiled graph or ONNX
  Runtime session set there (the radar encoder in the decoder's flush, which OpenVINO mis-evaluates).
- Feeds are checked against the spec exactly as ONNX Runtime's (`GraphSession.check_feeds`); outputs
  come back by spec name in the spec's dtypes.
- Radar shape buckets: the radar encoder and decoder of every radar bucket of the graphs they read are
  compiled too (same plan: precision and runner per graph), when the backend is built or, with
  `buckets_ahead=False`, at each bucket's first frame (`base.RadarBuckets`); the INT8 graphs have no buckets, so a plan
  with either in int8 runs both at full size.
"""

from __future__ import annotations

import time

import numpy as np

from sparc.runtime.engine.backends.base import (
    Backend,
    BackendError,
    RadarBuckets,
    best_candidates,
    bucket_slots,
    fastest_passed,
)
from sparc.runtime.engine.backends.choice import (
    OPENVINO,
    OPENVINO_SOURCE,
    ORT,
    RUNNERS,
    Candidate,
    best_plan,
    choose,
)
from sparc.runtime.engine.backends.custom_ops import manifest_ops
from sparc.runtime.engine.backends.openvino_check import Verdict, VerdictCache, cpu_id, run_check
from sparc.runtime.engine.backends.openvino_graph import (
    NATIVE_OPS,
    OV_PRECISIONS,
    OvGraph,
    compile_graph,
    import_openvino,
    infer,
)
from sparc.runtime.engine.backends.ort_sessions import GraphSession, shared_buckets
from sparc.runtime.engine.execution import CPU, ThreadBudget, cpu_cores
from sparc.runtime.engine.manifest import cached_sha256
from sparc.spec import BUCKET_GRAPHS, GRAPH_NAMES

RUN_PRECISIONS = (*OV_PRECISIONS, "best")
GRAPH_PRECISION = OPENVINO_SOURCE  # which exported graph an OpenVINO precision reads (else fp32)
BACKEND_KEY = OPENVINO  # the manifest's backend_validation key
NOT_ON_OPENVINO = "not compiled on OpenVINO (the graph runs in ONNX Runtime)"
UNCHECKED = "not checked on this CPU: the export stores no check frame (re-export to have it checked)"


def plan(manifest, precision: str, budget: ThreadBudget | None = None) -> dict[str, dict]:
    """Per graph {"runner": "openvino"|"ort", "precision", "reason"} from the recorded validation.

    "best": `choice.best_plan` over OpenVINO's and ONNX Runtime's passing records (re-timed on this CPU
    at `budget`'s threads where it is not the export's), so a graph runs in ONNX Runtime where that is
    faster; a graph without records in OpenVINO fp32. An explicit precision runs when it passed or was
    not validated, else the fastest OpenVINO precision that passed. A graph that passed in no OpenVINO
    precision runs in ONNX Runtime FP32."""
    if precision not in RUN_PRECISIONS:
        raise BackendError(f"--backend openvino --precision {precision!r}: use one of {RUN_PRECISIONS}")
    if precision == "best":
        return _best_plan(manifest, budget)
    records = manifest.backend_validation(BACKEND_KEY)
    out = {}
    for g in GRAPH_NAMES:
        rec = records.get(g, {})
        if not rec:
            out[g] = {"runner": "openvino", "precision": precision, "reason": "not validated on OpenVINO"}
            continue
        fastest = fastest_passed(rec, best_candidates(manifest, g, rec, GRAPH_PRECISION))
        mine = rec.get(precision, {})
        if mine.get("passed") is None:  # no record, or a precision the export could not check
            why = mine.get("worst", f"the export did not run OpenVINO {precision}")
            out[g] = {"runner": "openvino", "precision": precision, "reason": f"requested; {why}"}
        elif mine["passed"]:
            out[g] = {"runner": "openvino", "precision": precision, "reason": "requested, validated"}
        elif fastest:
            why = f"fastest that passed ({precision} failed)"
            out[g] = {
                "runner": "openvino",
                "precision": fastest,
                "reason": f"{why}: {rec[fastest]['ms']:.1f} ms",
            }
        else:
            out[g] = {"runner": "ort", "precision": "fp32", "reason": f"failed on OpenVINO ({_fails(rec)})"}
    return out


def _fails(rec: dict) -> str:
    return "; ".join(f"{p}: {r.get('worst', 'failed')}" for p, r in rec.items())


def _best_plan(manifest, budget: ThreadBudget | None) -> dict[str, dict]:
    """`plan` for "best": the fastest passing (runner, precision) per graph (`choice.best_plan`)."""
    from sparc.runtime.engine.backends.warmup import best_measure

    budget = budget or ThreadBudget(dict.fromkeys(GRAPH_NAMES, cpu_cores()))
    records = manifest.backend_validation(BACKEND_KEY)
    steps = best_plan(manifest, RUNNERS[BACKEND_KEY], best_measure(manifest, budget))
    out = {}
    for g, step in steps.items():
        rec = records.get(g, {})
        if step is None and not rec:
            out[g] = {"runner": "openvino", "precision": "fp32", "reason": "not validated on OpenVINO"}
        elif step is None:
            out[g] = {"runner": "ort", "precision": "fp32", "reason": f"failed on OpenVINO ({_fails(rec)})"}
        else:
            out[g] = step
            if step["runner"] == ORT and rec:
                failed = (
                    ""
                    if any(r.get("passed") for r in rec.values())
                    else f"; failed on OpenVINO ({_fails(rec)})"
                )
                step["reason"] = "ONNX Runtime " + step["reason"] + failed
    return out


def _ort_fallback(step: dict) -> str:
    """The ONNX Runtime precision a graph falls back to: best's fastest ONNX Runtime candidate, else fp32."""
    ort = [Candidate(**c) for c in step.get("candidates", []) if c["runner"] == ORT]
    chosen = choose(ort)
    return "fp32" if chosen is None else chosen.precision


class OpenVinoBackend(Backend):
    """The FP32 graphs in OpenVINO (CPU), per-graph precision; failing graphs in ONNX Runtime."""

    name = "openvino"

    def __init__(
        self,
        manifest,
        precision: str = "best",
        budget: ThreadBudget | None = None,
        buckets_ahead: bool = True,
    ):
        """buckets_ahead: compile every radar bucket's graphs now, else each at its first frame."""
        ov = import_openvino()
        if "fp32" not in manifest.precisions:
            raise BackendError(f"--backend openvino reads the fp32 graphs; {manifest.path} has none")
        self.precision = precision
        self.budget = budget or ThreadBudget({g: cpu_cores() for g in GRAPH_NAMES})
        self.plan = plan(manifest, precision, self.budget)
        self.version = ov.__version__
        self.cpu, self.cache = cpu_id(), VerdictCache()
        core = ov.Core()
        self.graphs: dict = {g: self._checked(manifest, core, g) for g in GRAPH_NAMES}
        sizes = shared_buckets(manifest, {g: self._source(g) for g in BUCKET_GRAPHS})
        self.buckets = RadarBuckets(
            sizes, lambda p: {g: self._open(manifest, core, g, p) for g in BUCKET_GRAPHS}, buckets_ahead
        )
        self.radar_buckets = tuple(self.buckets)
        self.specs = {g: s.spec for g, s in self.graphs.items()}
        self.native_ops = self._native_ops(manifest, getattr(core, "_sparc_ran", {}))

    def _native_ops(self, manifest, ran: dict[str, str]) -> dict[str, str]:
        """Which implementation ran each NATIVE_OPS op the export reaches: `add_sparc_ops`'s answer for
        the op (`ran`, per op) where a graph holding it runs on OpenVINO, else that it ran in ONNX
        Runtime (its function body)."""
        out = {}
        for entry in manifest.custom_ops:
            native = entry["name"]
            if native not in NATIVE_OPS or native not in manifest_ops(manifest):
                continue
            on_ov = any(
                self.plan.get(g, {}).get("runner") == OPENVINO for g in entry.get("graphs", GRAPH_NAMES)
            )
            if on_ov and native in ran:
                out[native] = ran[native]
            else:
                out.setdefault(native, NOT_ON_OPENVINO)
        return out

    def _source(self, graph: str) -> str:
        """The exported precision whose graph file `graph` reads under the plan."""
        step = self.plan[graph]
        return step["precision"] if step["runner"] == ORT else GRAPH_PRECISION.get(step["precision"], "fp32")

    def _open(self, manifest, core, graph: str, points: int | None = None):
        """The planned runner of one graph (points: of that radar bucket): OpenVINO or ORT FP32."""
        threads = self.budget.intra.get(graph, cpu_cores())
        step, src = self.plan[graph], self._source(graph)
        if step["runner"] == ORT:
            return GraphSession(manifest, graph, src, [CPU], threads, self.budget.spinning, points)
        spec = manifest.graph_spec(graph, src, points)
        path = manifest.verify_graph(graph, src, points)  # SHA-256 against the manifest before loading
        return OvGraph(core, path, graph, spec, step["precision"], threads)

    def _checked(self, manifest, core, graph: str):
        """The planned full-size runner of `graph`; an OpenVINO one only once it agrees with the
        export's check frame on this CPU (`_verdict`), else ONNX Runtime FP32 with the reason."""
        runner = self._open(manifest, core, graph)
        step = self.plan[graph]
        if step["runner"] != "openvino":
            return runner
        verdict = self._verdict(manifest, graph, runner, getattr(core, "_sparc_ops_build", ""))
        step["check"] = UNCHECKED if verdict is None else verdict.describe()
        if verdict is None or verdict.passed:
            return runner
        self.plan[graph] = {
            "runner": "ort",
            "precision": _ort_fallback(step),
            "reason": f"OpenVINO {step['precision']} disagrees with the export's reference on this CPU "
            f"({self.cpu}): {verdict.reason}",
            "check": step["check"],
        }
        return self._open(manifest, core, graph)

    def _verdict(self, manifest, graph: str, runner, kernels: str = "") -> Verdict | None:
        """The check of a compiled graph on this CPU, from the cache or run now; None without a
        stored check frame. `kernels`: the native kernels' build it ran with (part of the cache key)."""
        stored = manifest.check_data(graph)
        if stored is None:
            return None
        check_path, check_sha = stored
        graph_sha = cached_sha256(manifest.graph_path(graph, self._source(graph)))
        key = VerdictCache.key(
            self.cpu, f"{self.version} {kernels}".strip(), graph_sha, runner.precision, check_sha
        )
        verdict = self.cache.get(key)
        if verdict is None:
            verdict = run_check(runner.run, check_path, runner.precision)
            self.cache.put(key, verdict)
        return verdict

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        slots = bucket_slots(graph, feeds, self.buckets)
        return (self.graphs if slots is None else self.buckets[slots])[graph].run(feeds)

    def label(self) -> str:
        """camera_backbone=openvino/bf16 radar_encoder=ort/fp32 ... (the latency report's title); a
        graph moved to ONNX Runtime by its check on this CPU is marked so."""
        failed = " (OpenVINO failed its check on this CPU)"
        graphs = [
            f"{g}={s['runner']}/{s['precision']}{failed if s['runner'] == 'ort' and 'check' in s else ''}"
            for g, s in self.plan.items()
        ]
        ops = [  # native / EmbeddingBagPackedSum / standard-op, for an op that ran in OpenVINO
            f"{op}={ran.split(' ')[0]}" for op, ran in self.native_ops.items() if ran != NOT_ON_OPENVINO
        ]
        return " ".join(graphs + ops)

    def describe(self) -> dict:
        return {
            "backend": self.name,
            "precision": self.precision,
            "openvino": self.version,
            "cpu": self.cpu,
            "check_cache": str(self.cache.path),
            "graphs": {g: dict(s) for g, s in self.plan.items()},
            "threads": self.budget.to_dict(),
            "radar_buckets": list(self.radar_buckets),
            "radar_buckets_opened": list(self.buckets.opened),
            "native_ops": dict(self.native_ops),  # which implementation ran each NATIVE_OPS op, and why
        }

    def close(self) -> None:
        self.graphs.clear()
        self.buckets.clear()


def validation_runner(paths: dict[str, str], precision: str, threads: int = 2, timings: dict | None = None):
    """A validation Runner (graph, feeds) -> outputs of OpenVINO graphs; `timings[graph]` collects ms."""
    ov = import_openvino()
    core = ov.Core()
    compiled = {g: compile_graph(core, p, g, precision, threads) for g, p in paths.items()}
    requests = {g: c.create_infer_request() for g, c in compiled.items()}

    def run(graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        req = requests[graph]
        names = [o.get_any_name() for o in compiled[graph].outputs]
        start = time.perf_counter()
        infer(req, {i.get_any_name(): feeds[i.get_any_name()] for i in compiled[graph].inputs})
        if timings is not None:
            timings.setdefault(graph, []).append((time.perf_counter() - start) * 1e3)
        return {n: np.array(req.get_tensor(n).data, copy=True) for n in names}

    return run
