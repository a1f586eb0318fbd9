"""The load-time check of an OpenVINO-compiled graph on the CPU it runs on.

OpenVINO compiles a graph for the CPU it loads on (its kernels and fused-subgraph code differ by ISA),
so the export's OpenVINO verdict, made on the export machine, does not carry to another CPU. At load
the backend runs each compiled graph on the export's stored check frame (`Manifest.check_data`: one
frame's inputs and the torch FP32 outputs) and compares every output column by column (`compare`): a
column is one index of the last axis of a (rows, ...) output (boxes[:, 6] is the yaw), the channel of
an (N, C, H, W) feature map, and it agrees when enough of its rows are within a tolerance scaled by
that column's own magnitude, so a wrong column cannot hide behind the others. The rows of a top-k
group (detections, pushed memory) are matched first when the order differs (near-equal scores).

Verdicts are cached per CPU (model name and ISA flags), OpenVINO version, graph, precision and check
frame in a small JSON file (`VerdictCache`: CACHE_ENV, else `openvino_checks.json` in the per-user
cache folder, `sparc.runtime.user_cache`); a cache that cannot be read or written only costs the check
again.
"""

from __future__ import annotations

import hashlib
import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sparc.runtime.user_cache import JsonCache, user_cache_path
from sparc.spec import COUNTER_OUTPUTS

INPUT_PREFIX, OUTPUT_PREFIX = "in.", "out."  # array names in a check frame's .npz
CACHE_ENV = "SPARC_OPENVINO_CHECK_CACHE"  # path of the verdict cache file (overrides the default)
CACHE_FILE = "openvino_checks.json"  # in the per-user cache folder (sparc.runtime.user_cache)
CACHE_VERSION = 2  # of the cache's keys and entries (JsonCache)


@dataclass(frozen=True)
class ColumnTolerance:
    atol: float
    rtol: float  # times the column's max |reference|
    rows: float  # fraction of a column's rows that must be within atol + rtol * max|column|


# Per OpenVINO precision, against the torch FP32 reference. Looser than the export's validation (this
# check is for a wrong kernel on another CPU, not for rounding): f32 kernels agree with torch to ~1e-4.
TOLERANCES = {
    "fp32": ColumnTolerance(1e-3, 1e-3, 0.98),
    "bf16": ColumnTolerance(0.05, 0.03, 0.9),
    "int8": ColumnTolerance(0.05, 0.25, 0.9),
}
# Outputs that share one row order (a top-k selection) and the outputs whose rows are matched by
# (centre, label) of a detection and (position, velocity, age) of a memory entry.
ROW_GROUPS = (
    (("scores", "labels", "boxes", "box_valid"), ("boxes", "labels")),
    (
        ("new_mem_ref", "new_mem_vel", "new_mem_age", "new_mem_embed", "new_mem_pose"),
        ("new_mem_ref", "new_mem_vel", "new_mem_age"),
    ),
)


def load_check_frame(path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(inputs, reference outputs) of a stored check frame."""
    with np.load(path, allow_pickle=False) as z:
        ins = {k[len(INPUT_PREFIX) :]: z[k] for k in z.files if k.startswith(INPUT_PREFIX)}
        outs = {k[len(OUTPUT_PREFIX) :]: z[k] for k in z.files if k.startswith(OUTPUT_PREFIX)}
    return ins, outs


def columns(a: np.ndarray) -> np.ndarray:
    """(rows, columns) view of an output: (N, C, H, W) -> (N*H*W, C); (R, ...) -> (R, prod(...))."""
    a = np.asarray(a)
    if a.ndim == 4:
        return np.moveaxis(a, 1, -1).reshape(-1, a.shape[1])  # (N*H*W, C)
    return a.reshape(a.shape[0] if a.ndim else 1, -1)  # (R, prod(rest))


def column_agreement(ref: np.ndarray, test: np.ndarray, tol: ColumnTolerance) -> np.ndarray:
    """Per column, the fraction of rows of `test` that agree with `ref` (exact for integer and bool
    outputs, else within atol + rtol * max|ref column|; a non-finite value never agrees)."""
    r, t = columns(ref), columns(test)
    if r.dtype.kind in "biu":
        return (r == t).mean(axis=0)
    r, t = r.astype(np.float64), t.astype(np.float64)
    limit = tol.atol + tol.rtol * np.abs(r).max(axis=0)  # (columns,)
    ok = np.isfinite(t) & (np.abs(t - r) <= limit)
    return ok.mean(axis=0)


def _failures(ref: dict, test: dict, names, tol: ColumnTolerance) -> list[tuple[str, int, float]]:
    """(output, column, agreement) of every column below tol.rows."""
    bad = []
    for n in names:
        if ref[n].shape != test[n].shape:
            bad.append((n, -1, 0.0))
            continue
        agree = column_agreement(ref[n], test[n], tol)
        bad += [(n, int(c), float(agree[c])) for c in np.flatnonzero(agree < tol.rows)]
    return bad


def _row_key(outs: dict, names) -> np.ndarray:
    """(rows, k) matching key: up to 3 leading values per row of each output, integers weighted so a
    different label is never the nearest."""
    keys = [
        columns(outs[n]).astype(np.float64)[:, :3] * (1000.0 if outs[n].dtype.kind in "biu" else 1.0)
        for n in names
    ]
    return np.concatenate(keys, axis=1)


def match_rows(ref_key: np.ndarray, test_key: np.ndarray) -> np.ndarray:
    """perm with test_key[perm] ~ ref_key: greedy one-to-one nearest neighbours, closest pairs first."""
    d2 = ((ref_key[:, None, :] - test_key[None, :, :]) ** 2).sum(-1)  # (R, T)
    perm, used = -np.ones(len(ref_key), dtype=np.int64), np.zeros(len(test_key), dtype=bool)
    for flat in np.argsort(d2, axis=None, kind="stable"):
        i, j = divmod(int(flat), d2.shape[1])
        if perm[i] < 0 and not used[j]:
            perm[i], used[j] = j, True
    return perm


def compare(ref: dict, test: dict, precision: str) -> list[str]:
    """What disagrees, one line per wrong column (empty: the outputs agree). Report counters are
    not compared; a top-k group's rows are matched when that leaves fewer wrong columns."""
    tol = TOLERANCES[precision]
    names = [n for n in ref if n not in COUNTER_OUTPUTS]
    missing = [n for n in names if n not in test]
    if missing:
        return [f"outputs {missing} missing"]
    grouped = {n for group, _ in ROW_GROUPS for n in group}
    bad = _failures(ref, test, [n for n in names if n not in grouped], tol)
    for group, key in ROW_GROUPS:
        group, key = [n for n in group if n in names], [n for n in key if n in names]
        if not group:
            continue
        found = _failures(ref, test, group, tol)
        if found and key and all(ref[n].shape == test[n].shape for n in group):
            perm = match_rows(_row_key(ref, key), _row_key(test, key))
            matched = _failures(ref, {n: test[n][perm] for n in group}, group, tol)
            found = min(found, matched, key=len)
        bad += found
    return [_describe(n, c, a, ref[n], tol) for n, c, a in bad]


def _describe(name: str, col: int, agree: float, ref: np.ndarray, tol: ColumnTolerance) -> str:
    if col < 0:
        return f"{name}: wrong shape"
    where = {1: name, 2: f"{name}[:, {col}]"}.get(ref.ndim, f"{name} column {col}")
    return f"{where}: {agree:.1%} of rows agree (need {tol.rows:.0%})"


@dataclass
class Verdict:
    passed: bool
    reason: str  # what disagreed (the first wrong columns), or "agrees with the export's reference"
    cached: bool = False  # from the verdict cache, not run now

    def describe(self) -> str:
        state = "passed" if self.passed else "FAILED"
        return f"checked on this CPU: {state}{' (cached)' if self.cached else ''}: {self.reason}"


def run_check(run, check_path, precision: str, shown: int = 3) -> Verdict:
    """Runs `run(feeds) -> outputs` on the stored check frame and compares (`compare`); a run that
    raises fails the check with the error as its reason."""
    feeds, ref = load_check_frame(check_path)
    try:
        outs = run(feeds)
    except Exception as e:  # OpenVINO raises RuntimeError subclasses of its own
        return Verdict(False, f"running the check frame raised {type(e).__name__}: {str(e)[:300]}")
    bad = compare(ref, outs, precision)
    if not bad:
        return Verdict(True, "agrees with the export's reference column by column")
    more = f" (+{len(bad) - shown} more columns)" if len(bad) > shown else ""
    return Verdict(False, "; ".join(bad[:shown]) + more)


def cpu_id() -> str:
    """The CPU as the compiled code sees it: model name and a digest of its ISA flags (virtual
    machines often report one model name for CPUs of different ISAs)."""
    info: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            info.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    model = info.get("model name") or platform.processor() or platform.machine()
    flags = " ".join(sorted((info.get("flags") or info.get("Features") or "").split()))
    return f"{model} [isa {hashlib.sha256(flags.encode()).hexdigest()[:12]}]"


def cache_path() -> Path:
    return user_cache_path(CACHE_FILE, env=CACHE_ENV)


class VerdictCache:
    """{key: {"passed", "reason", "stored"}} in the per-user JSON cache; unreadable or unwritable:
    kept in this process only."""

    def __init__(self, path: Path | None = None):
        self.store = JsonCache(path or cache_path(), CACHE_VERSION)
        self.path = self.store.path

    @staticmethod
    def key(cpu: str, openvino: str, graph_sha: str, precision: str, check_sha: str) -> str:
        return f"{cpu} | openvino {openvino} | graph {graph_sha[:16]} | {precision} | check {check_sha[:16]}"

    def get(self, key: str) -> Verdict | None:
        e = self.store.get(key)
        if e is None or not isinstance(e.get("passed"), bool):
            return None
        return Verdict(e["passed"], str(e.get("reason", "")), cached=True)

    def put(self, key: str, verdict: Verdict) -> None:
        self.store.put(key, {"passed": verdict.passed, "reason": verdict.reason})
