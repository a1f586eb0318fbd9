"""The warm-up at run start: graphs timed on this CPU, for `--precision best` and `--schedule auto`.

- `best`: each passing candidate of a graph with more than one is timed on the export's stored check
  frame (`best_measure`), so the choice is this CPU's, from times taken one after another
  (`choice.best_plan`). The export's own times are not enough even on the export's CPU: they are taken
  minutes apart during validation, under whatever else the machine ran (measured on the AVX2 EPYC, an
  export beside other jobs timed OpenVINO's decoder at 873 ms and ONNX Runtime's at 682, and `best`
  took ONNX Runtime's; run alone they take 230 and 383 ms).
- `auto` (autoschedule.py): each planned graph timed at 1 thread and at every core, the schedule chosen
  from that thread scaling for the run's objective (`schedules.choose_schedule`).

A time is one untimed run and the median of WARMUP_RUNS timed ones, cached per CPU, runner version,
graph file, precision and thread count in a small JSON file (`TimingCache`: TIMING_CACHE_ENV, else
`timings.json` in the per-user cache folder, `sparc.runtime.user_cache`), so only the first run of an
export on a machine pays (tiny on a 2-core EPYC: some seconds per graph). An export without check frames (older ones) cannot be timed: `best` keeps the export's
times and `auto` the default schedule, and describe() says so.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sparc.runtime.engine.backends.choice import OPENVINO, OPENVINO_SOURCE, ORT, Candidate
from sparc.runtime.engine.backends.openvino_check import cpu_id, load_check_frame
from sparc.runtime.engine.execution import CPU, ThreadBudget, cpu_cores
from sparc.runtime.engine.manifest import cached_sha256
from sparc.runtime.user_cache import JsonCache, user_cache_path

TIMING_CACHE_ENV = "SPARC_TIMING_CACHE"  # path of the timing cache file (overrides the default)
TIMING_CACHE_FILE = "timings.json"  # in the per-user cache folder (sparc.runtime.user_cache)
TIMING_CACHE_VERSION = 1  # of the cache's keys and entries (JsonCache)
WARMUP_RUNS = 2  # timed runs per configuration, after one untimed run


def timing_cache_path() -> Path:
    return user_cache_path(TIMING_CACHE_FILE, env=TIMING_CACHE_ENV)


class TimingCache:
    """{key: {"ms", "stored"}} in the per-user JSON cache; unreadable or unwritable: kept in this
    process only."""

    def __init__(self, path: Path | None = None):
        self.store = JsonCache(path or timing_cache_path(), TIMING_CACHE_VERSION)
        self.path = self.store.path

    def get(self, key: str) -> float | None:
        ms = (self.store.get(key) or {}).get("ms")
        return float(ms) if isinstance(ms, (int, float)) and ms > 0 else None

    def put(self, key: str, ms: float) -> None:
        self.store.put(key, {"ms": round(float(ms), 3)})


def time_call(run, feeds: dict[str, np.ndarray], runs: int = WARMUP_RUNS) -> float:
    """ms of `run(feeds)`: one untimed run, then the median of `runs` timed ones."""
    run(feeds)
    times = []
    for _ in range(max(1, runs)):
        start = time.perf_counter()
        run(feeds)
        times.append((time.perf_counter() - start) * 1e3)
    return float(np.median(times))


def _versions(runner: str) -> str:
    if runner == OPENVINO:
        import openvino

        return f"openvino {openvino.__version__}"
    import onnxruntime

    return f"onnxruntime {onnxruntime.__version__}"


def _source(runner: str, precision: str) -> str:
    """The exported precision whose graph file a (runner, precision) reads."""
    return OPENVINO_SOURCE.get(precision, "fp32") if runner == OPENVINO else precision


def open_runner(manifest, graph: str, runner: str, precision: str, threads: int, core=None):
    """A full-size `graph` in `runner` at `precision` with `threads` intra-op threads (.run(feeds))."""
    if runner == ORT:
        from sparc.runtime.engine.backends.ort_sessions import GraphSession

        return GraphSession(manifest, graph, precision, [CPU], threads, spinning=False)
    from sparc.runtime.engine.backends.openvino_graph import OvGraph, import_openvino

    core = core or import_openvino().Core()
    src = _source(runner, precision)
    path = manifest.verify_graph(graph, src)
    return OvGraph(core, path, graph, manifest.graph_spec(graph, src), precision, threads)


class Warmup:
    """Times (runner, precision, threads) of an export's graphs on their check frames, cached."""

    def __init__(self, manifest, cache: TimingCache | None = None, runs: int = WARMUP_RUNS):
        self.manifest, self.runs = manifest, runs
        self.cpu, self.cache = cpu_id(), cache or TimingCache()

    def key(self, graph: str, runner: str, precision: str, threads: int) -> str:
        """The cache key of one time: this CPU, the runner's version, the graph file, precision, threads."""
        sha = cached_sha256(self.manifest.graph_path(graph, _source(runner, precision)))
        return (
            f"{self.cpu} | {_versions(runner)} | graph {sha[:16]} | {runner} {precision} | {threads} threads"
        )

    def ms(self, graph: str, runner: str, precision: str, threads: int) -> float | None:
        """ms of one call on this CPU; None when the export stores no check frame for `graph`."""
        stored = self.manifest.check_data(graph)
        if stored is None:
            return None
        key = self.key(graph, runner, precision, threads)
        ms = self.cache.get(key)
        if ms is None:
            feeds, _ = load_check_frame(stored[0])
            ms = time_call(
                open_runner(self.manifest, graph, runner, precision, threads).run, feeds, self.runs
            )
            self.cache.put(key, ms)
        return ms


def best_measure(manifest, budget: ThreadBudget, warmup: Warmup | None = None):
    """The `measure(graph, candidate)` of `choice.best_plan` for this run: this CPU's time (cached), or
    None where it cannot be timed (no check frame: the export's time stands). Graphs with a single
    candidate are not timed (nothing to choose)."""
    warm = warmup or Warmup(manifest)
    from sparc.runtime.engine.backends.choice import candidates

    def measure(graph: str, c: Candidate) -> float | None:
        if len(candidates(manifest, graph, (ORT, OPENVINO))) < 2:
            return None
        return warm.ms(graph, c.runner, c.precision, budget.intra.get(graph, cpu_cores()))

    return measure
