"""One end-to-end `sparc-bench` run on a reduced tiny config, shared by the benchmark tests.

Checkpoint, quick (graph-only) exports, sweep exports and the recording are cached in pytest's cache under
a key of the model/exporter sources (prepare.source_key), so a re-run with unchanged code only measures.
The run itself is small: 3 configurations (4 with OpenVINO installed) x 2 repeats of 2 frames, an
untimed accuracy pass of each over the 3-frame recording, and a sweep of 2 radar point counts (one is
the base export, so one extra export; no queries axis).
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import pytest

# OpenVINO's fp32 rung of the quick (unvalidated) export, when the extra is installed
OPENVINO = importlib.util.find_spec("openvino") is not None
BENCH_BACKENDS = ("ort", *(("openvino",) if OPENVINO else ()), "torch-eager")
# the checkpoint and exports of the shared cache: every run on it names them, so it reuses them
MODEL_ARGS = ("--variants", "tiny", "--reduced", "--quick-export", "--set", "max_radar_points=1024")
BENCH_ARGS = (
    *MODEL_ARGS,
    "--backends",
    *BENCH_BACKENDS,
    "--precisions",
    "fp32",
    "--schedules",
    "sequential",
    "pipelined",
    "--frames",
    "2",
    "--warmup",
    "1",
    "--repeats",
    "2",
    "--pause",
    "0.1",
    "--scaling-variant",
    "tiny",
    "--points",
    "256",
    "1024",
    "--queries",  # no queries axis: its sweep export is the same path as the points axis's (20 s)
    "--scaling-rounds",
    "1",
)


def bench(args, timeout: float = 1500) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sparc.benchmarks.cli", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="session")
def run_bench(source_cache, tmp_path_factory):
    """`run(args, name)`: one sparc-bench run with ARGS into a fresh folder NAME, on the shared cache of
    checkpoint, exports and recording; {"proc", "out", "doc"} (doc: results.json, None without one)."""
    from sparc.benchmarks.prepare import source_key

    cache = source_cache("sparc_bench", source_key())

    def run(args, name: str) -> dict:
        out = tmp_path_factory.mktemp(name)
        proc = bench(["-o", str(out), "--cache", str(cache), *args])
        doc = json.loads((out / "results.json").read_text()) if (out / "results.json").is_file() else None
        return {"proc": proc, "out": out, "doc": doc}

    return run


@pytest.fixture(scope="session")
def bench_run(run_bench) -> dict:
    """{"proc", "out", "doc"} of one reduced sparc-bench run."""
    return run_bench(BENCH_ARGS, "bench")
