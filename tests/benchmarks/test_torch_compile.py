"""torch.compile's pieces: the output check against eager, a failure to compile as a typed error with
torch's reason, and (slow) a sparc-bench run with torch.compile beside torch eager.

The run compiles with torch.compile's "eager" backend (dynamo's capture, no code generation): the
harness is the same for inductor, which takes many minutes on the shared 2-core machine (the reduced
graphs under load did not finish in 13 minutes; dynamo's capture alone took 67 s there)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sparc.benchmarks.torch_compile import (
    CompileFailed,
    CompileSettings,
    compare,
    compile_and_call,
    merge_checks,
)

from .conftest import MODEL_ARGS


def test_compare_gives_the_largest_difference_and_the_lowest_cosine_output():
    want = {"a": np.array([1.0, 0.0]), "b": np.array([1.0, 1.0])}
    got = {"a": np.array([1.0, 0.5]), "b": np.array([1.0, 1.0])}
    chk = compare(got, want)
    assert chk["max_abs"] == pytest.approx(0.5)
    assert chk["cosine"] == pytest.approx(1.0 / math.sqrt(1.25))
    assert chk["worst"] == "a"


def test_a_nan_output_is_the_worst_check():
    bad = compare({"a": np.array([np.nan, 1.0])}, {"a": np.array([1.0, 1.0])})
    good = compare({"b": np.array([1.0])}, {"b": np.array([1.0])})
    merged = merge_checks(good, bad)
    assert merged["worst"] == "a" and math.isnan(merged["cosine"]) and math.isnan(merged["max_abs"])


def _failing_backend(gm, example_inputs):
    raise RuntimeError("no C++ compiler on this machine")


def test_a_failure_to_compile_raises_compile_failed_with_torch_s_reason():
    import torch

    module = torch.nn.Linear(4, 2)
    with pytest.raises(CompileFailed, match="fusion_decoder.*no C\\+\\+ compiler") as info:
        compile_and_call(
            module, lambda m: m(torch.ones(1, 4)), CompileSettings(backend=_failing_backend), "fusion_decoder"
        )
    assert "no C++ compiler" in info.value.reason


def test_a_compiled_module_returns_what_eager_returns_and_its_first_call_time():
    import torch

    module = torch.nn.Linear(4, 2)
    x = torch.randn(3, 4)
    compiled, out, sec = compile_and_call(
        module, lambda m: m(x), CompileSettings(backend="eager"), "camera_backbone"
    )
    torch.testing.assert_close(out, module(x))
    torch.testing.assert_close(compiled(x), module(x))
    assert sec > 0


COMPILE_ARGS = (
    *MODEL_ARGS,
    "--backends",
    "torch-eager",
    "torch-compile",
    "--precisions",
    "fp32",
    "--schedules",
    "sequential",
    "--frames",
    "2",
    "--warmup",
    "1",
    "--repeats",
    "1",
    "--pause",
    "0.1",
    "--no-accuracy",
    "--no-scaling",
    "--no-plot",
    "--triad-mb",
    "64",
    "--compile-backend",
    "eager",
)


@pytest.fixture(scope="module")
def compile_run(run_bench) -> dict:
    """A reduced sparc-bench run of torch eager and torch.compile (dynamo's eager backend; the shared
    run's cache)."""
    run = run_bench(COMPILE_ARGS, "bench_compile")
    proc = run["proc"]
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return {"doc": run["doc"], "md": (run["out"] / "results.md").read_text()}


@pytest.mark.slow
def test_torch_compile_row_has_compile_time_and_a_check_against_eager(compile_run):
    doc = compile_run["doc"]
    row = next(r for r in doc["rows"] if r["backend"] == "torch-compile")
    comp = row["compile"]
    assert set(comp["by_graph"]) == {"camera_backbone", "radar_encoder", "fusion_decoder"}
    assert comp["seconds"] == pytest.approx(sum(comp["by_graph"].values())) and comp["errors"] == {}
    for g, chk in comp["check"].items():
        assert chk["cosine"] > 0.999, (g, chk)  # the captured graphs against FP32 eager
    assert row["setup_s"] >= comp["seconds"]  # compiled during setup, before the timed repeats
    names = {r["name"] for r in doc["ratios"]}
    assert {"torch-compile vs torch eager", "torch-compile vs torch eager: fusion_decoder"} <= names
    assert "backend=eager" in row["describe"]["compiler"]
    assert "## torch.compile" in compile_run["md"]
