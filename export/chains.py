"""The graph chains of the validation: all three graphs per frame with the decoder memory carried from
frame to frame (`run_chain`), each graph on a reference chain's inputs (`run_isolated`), and the ONNX
Runtime runner (`ort_runner`: sessions from the runtime's session factory, as `sparc-run` makes them).
Both chains run graph by graph (every frame through one graph before the next graph starts; only the
decoder carries state), so a runner needs one graph's session at a time.

A frame is a dict of the preprocessed inputs, `ego_delta`, `dt` and `prev_exists` included
(sparc.export.frames computes them with the runtime's `MemoryState`); the chains carry only the memory
tensors (sparc.spec's state pairs), unchanged, so a backend's non-finite memory shows in the next
frame's comparison instead of being reset as the runtime resets it.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from sparc.runtime.procstats import release_free_heap
from sparc.spec import GRAPH_NAMES, graph_specs, initial_state

Runner = Callable[[str, dict[str, np.ndarray]], dict[str, np.ndarray]]
# ORT intra-op threads for validation sessions (spinning off: torch shares the process and the cores).
VALIDATION_THREADS = 2
# Every export validation session (ort_runner, the FP16 and INT8 measurements): spinning off, ORT's errors
# only, and no CPU arena or memory pattern, so what a run allocated is freed when it ends instead of
# staying with the session (peak RSS of a tiny export 3.78 -> 1.54 GB, at the same CPU time).
VALIDATION_SESSION = {
    "intra_op_threads": VALIDATION_THREADS,
    "allow_spinning": False,
    "log_severity": 3,
    "arena": False,
    "memory_pattern": False,
}


def run_chain(run: Runner, cfg, precision: str, frames: list[dict[str, np.ndarray]]) -> list[dict]:
    """Outputs of all three graphs per frame; each graph's state (the decoder's memory) is carried from
    frame to frame."""
    return _graph_by_graph(run, cfg, precision, frames, None)


def run_isolated(run: Runner, cfg, precision: str, frames: list[dict], ref_chain: list[dict]) -> list[dict]:
    """Each graph on the reference chain's inputs of that graph (its features and its memory)."""
    return _graph_by_graph(run, cfg, precision, frames, ref_chain)


def _graph_by_graph(run: Runner, cfg, precision: str, frames: list[dict], ref_chain: list[dict] | None):
    """Every frame through one graph, then the next graph. A graph's inputs and state come from its own
    chain's outputs of that frame (ref_chain None) or from the reference chain's."""
    specs = graph_specs(cfg, precision)
    results: list[dict] = [{} for _ in frames]
    for graph in GRAPH_NAMES:
        spec = specs[graph]
        state = initial_state(spec)
        for i, (frame, outs) in enumerate(zip(frames, results)):
            given = outs if ref_chain is None else ref_chain[i]
            available = {**frame, **state, **given}
            feeds = {t.name: np.ascontiguousarray(available[t.name], dtype=t.dtype) for t in spec.inputs}
            outs.update(run(graph, feeds))
            state = {s_in: given[s_out] for s_in, s_out in spec.state_pairs()}
    return results


def ort_runner(
    paths: dict[str, str],
    threads: int = VALIDATION_THREADS,
    timings: dict[str, list[float]] | None = None,
    one_at_a_time: bool = False,
) -> Runner:
    """ONNX Runtime CPU sessions from the runtime's session factory (registered kernels plugged in as
    `sparc-run` plugs them in), set up as VALIDATION_SESSION, each made at its graph's first call. The
    sessions live as long as the runner; with `one_at_a_time` a call to another graph ends the previous
    graph's session first (for callers that run graph by graph, as run_chain and run_isolated do: the
    large preset's camera runs without the other two sessions resident). `timings[graph]` collects the
    ms of each call when given."""
    from sparc.runtime.engine.backends import ort_sessions

    sessions: dict[str, object] = {}

    def session(graph: str):
        if graph not in sessions:
            if one_at_a_time and sessions:
                sessions.clear()
                release_free_heap()
            opts = {**VALIDATION_SESSION, "intra_op_threads": threads}
            sessions[graph] = ort_sessions.create_session(paths[graph], **opts)
        return sessions[graph]

    def run(graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        s = session(graph)
        names = [o.name for o in s.get_outputs()]
        start = time.perf_counter()
        outs = s.run(names, {i.name: feeds[i.name] for i in s.get_inputs()})
        if timings is not None:
            timings.setdefault(graph, []).append((time.perf_counter() - start) * 1e3)
        return dict(zip(names, outs))

    return run
