"""The warm-up at run start: graphs timed on this CPU, for `--precision best` and `--schedule auto`.

- `best`: the passing candidates of a graph with more than one are timed together on the export's
  stored check frame (`best_measure`), so the choice is this CPU's, from times taken side by side
  (`choice.best_plan`). The radar encoder and decoder are timed in the radar bucket the check frame's
  points run in (`bucket_feeds`), as recorded frames run them: the engines gain unequally from the
  buckets (AVX2 EPYC, decoder full size -> 1024-slot bucket: OpenVINO 705 -> 231 ms, ONNX Runtime
  654 -> 383), so a full-size time can rank them the wrong way round. The export's own times are not
  enough even on the export's CPU: they are taken minutes apart during validation, under whatever else the machine ran (measured on the AVX2 EPYC, an
  export beside other jobs timed OpenVINO's decoder at 873 ms and ONNX Runtime's at 682, and `best`
  took ONNX Runtime's; run alone they take 230 and 383 ms).
- `auto` (autoschedule.py): each planned graph timed at 1 thread and at every core, the schedule chosen
  from that thread scaling for the run's objective (`schedules.choose_schedule`).

The configurations of one graph are timed together (`Warmup.times`): one untimed run of each, then
WARMUP_RUNS rounds in which each runs once, each configuration's fastest run its time, so a burst of
other work on the machine hits all of them alike (measured on the AVX2 EPYC: timed one after another,
a warm-up gave OpenVINO's INT8 camera 459 ms against 254-266 ms in steady state, and `best` ran the
camera on ONNX Runtime's INT8 at 305). A time is cached per CPU, runner version,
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
from sparc.runtime.preprocess.radar_order import RadarOrder
from sparc.runtime.user_cache import JsonCache, user_cache_path
from sparc.spec import BUCKET_GRAPHS, bucket_config, radar_bucket

TIMING_CACHE_ENV = "SPARC_TIMING_CACHE"  # path of the timing cache file (overrides the default)
TIMING_CACHE_FILE = "timings.json"  # in the per-user cache folder (sparc.runtime.user_cache)
TIMING_CACHE_VERSION = 3  # of the cache's keys and entries (JsonCache); 3: fastest of interleaved rounds
WARMUP_RUNS = 3  # timed rounds over a graph's configurations, after one untimed run of each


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


def time_calls(runs: dict, feeds: dict, rounds: int = WARMUP_RUNS) -> dict:
    """{key: ms} of each `runs[key](feeds[key])`: one untimed run of each, then `rounds` rounds in which
    each runs once; a key's time is its fastest timed run."""
    for key, run in runs.items():
        run(feeds[key])
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(max(1, rounds)):
        for key, run in runs.items():
            start = time.perf_counter()
            run(feeds[key])
            best[key] = min(best[key], (time.perf_counter() - start) * 1e3)
    return best


def _versions(runner: str) -> str:
    if runner == OPENVINO:
        import openvino

        return f"openvino {openvino.__version__}"
    import onnxruntime

    return f"onnxruntime {onnxruntime.__version__}"


def _source(runner: str, precision: str) -> str:
    """The exported precision whose graph file a (runner, precision) reads."""
    return OPENVINO_SOURCE.get(precision, "fp32") if runner == OPENVINO else precision


def open_runner(
    manifest, graph: str, runner: str, precision: str, threads: int, core=None, points: int | None = None
):
    """`graph` (points: of that radar bucket, else full size) in `runner` at `precision` with `threads`
    intra-op threads (.run(feeds))."""
    if runner == ORT:
        from sparc.runtime.engine.backends.ort_sessions import GraphSession

        return GraphSession(manifest, graph, precision, [CPU], threads, spinning=False, points=points)
    from sparc.runtime.engine.backends.openvino_graph import OvGraph, import_openvino

    core = core or import_openvino().Core()
    src = _source(runner, precision)
    path = manifest.verify_graph(graph, src, points)
    return OvGraph(core, path, graph, manifest.graph_spec(graph, src, points), precision, threads)


def check_slots(manifest, graph: str, feeds: dict[str, np.ndarray], source: str) -> int | None:
    """The radar bucket (slot count) a frame with these full-size feeds runs `graph` in from the
    `source` precision's graphs, as the radar preprocessing picks it (`radar_bucket`); None: full size
    (not a bucket graph, no bucket holds the frame's points, or the export has none)."""
    if graph not in BUCKET_GRAPHS:
        return None
    full = manifest.config.max_radar_points
    slots = radar_bucket(int(np.count_nonzero(feeds["radar_valid"])), manifest.radar_buckets(source), full)
    return None if slots == full else slots


def bucket_feeds(
    manifest, graph: str, feeds: dict[str, np.ndarray], source: str, slots: int
) -> dict[str, np.ndarray]:
    """Full-size feeds of a BUCKET_GRAPHS graph cut to the `source` precision's `slots`-slot bucket
    graph: the preprocessing puts the kept points first, so the point arrays keep their first `slots`
    rows, and the radar encoder's index inputs are computed again at that slot count."""
    spec = manifest.graph_spec(graph, source, slots)
    points, valid = feeds["radar_points"][:slots], feeds["radar_valid"][:slots]  # (slots, 7), (slots,)
    indices = RadarOrder(bucket_config(manifest.config, slots))(points, valid)
    out = {}
    for t in spec.inputs:
        if t.name in indices:
            out[t.name] = indices[t.name]
        elif feeds[t.name].shape == tuple(t.shape):
            out[t.name] = feeds[t.name]
        else:
            out[t.name] = feeds[t.name][:slots]  # (slots, ...): a per-slot radar array
    return out


class Warmup:
    """Times (runner, precision, threads) of an export's graphs on their check frames, cached."""

    def __init__(self, manifest, cache: TimingCache | None = None, runs: int = WARMUP_RUNS):
        self.manifest, self.runs = manifest, runs
        self.cpu, self.cache = cpu_id(), cache or TimingCache()
        self._frames: dict[str, dict[str, np.ndarray] | None] = {}  # graph -> its check frame's feeds

    def feeds(self, graph: str) -> dict[str, np.ndarray] | None:
        """The full-size inputs of `graph`'s stored check frame (read once); None when there is none."""
        if graph not in self._frames:
            stored = self.manifest.check_data(graph)
            self._frames[graph] = None if stored is None else load_check_frame(stored[0])[0]
        return self._frames[graph]

    def slots(self, graph: str, runner: str, precision: str) -> int | None:
        """The radar bucket the check frame runs `graph` in for (runner, precision); None: full size."""
        feeds = self.feeds(graph)
        return None if feeds is None else check_slots(self.manifest, graph, feeds, _source(runner, precision))

    def key(self, graph: str, runner: str, precision: str, threads: int) -> str:
        """The cache key of one time: this CPU, the runner's version, the graph file (of the radar
        bucket timed), precision, threads."""
        slots = self.slots(graph, runner, precision)
        path = self.manifest.graph_path(graph, _source(runner, precision), slots)
        where = f"{slots} radar slots" if slots else "full size"
        return (
            f"{self.cpu} | {_versions(runner)} | graph {cached_sha256(path)[:16]} {where} | "
            f"{runner} {precision} | {threads} threads"
        )

    def ms(self, graph: str, runner: str, precision: str, threads: int) -> float | None:
        """ms of one call on this CPU (`times` of this configuration alone)."""
        return self.times(graph, [(runner, precision, threads)]).get((runner, precision, threads))

    def times(self, graph: str, configs: list[tuple[str, str, int]]) -> dict[tuple, float]:
        """{(runner, precision, threads): ms} of one call of `graph` on this CPU, in the radar bucket its
        check frame runs in; the configurations not cached are timed together (`time_calls`). {} when
        the export stores no check frame for `graph`."""
        feeds = self.feeds(graph)
        if feeds is None:
            return {}
        keys = {c: self.key(graph, *c) for c in dict.fromkeys(configs)}
        out = {c: self.cache.get(k) for c, k in keys.items()}
        todo = [c for c, ms in out.items() if ms is None]
        runs, inputs = {}, {}
        for runner, precision, threads in todo:
            slots = self.slots(graph, runner, precision)
            src = _source(runner, precision)
            inputs[(runner, precision, threads)] = (
                bucket_feeds(self.manifest, graph, feeds, src, slots) if slots else feeds
            )
            runs[(runner, precision, threads)] = open_runner(
                self.manifest, graph, runner, precision, threads, points=slots
            ).run
        for c, ms in time_calls(runs, inputs, self.runs).items():
            self.cache.put(keys[c], ms)
            out[c] = ms
        return out


def best_measure(manifest, budget: ThreadBudget, warmup: Warmup | None = None):
    """The `measure(graph, candidate)` of `choice.best_plan` for this run: this CPU's time (cached), or
    None where it cannot be timed (no check frame: the export's time stands). Graphs with a single
    candidate are not timed (nothing to choose)."""
    warm = warmup or Warmup(manifest)
    from sparc.runtime.engine.backends.choice import candidates

    def measure(graph: str, c: Candidate) -> float | None:
        cands = candidates(manifest, graph, (ORT, OPENVINO))
        if len(cands) < 2:
            return None
        threads = budget.intra.get(graph, cpu_cores())
        times = warm.times(graph, [(x.runner, x.precision, threads) for x in cands])
        return times.get((c.runner, c.precision, threads))

    return measure
