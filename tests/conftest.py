"""Markers of the whole suite, set at collection, and the pytest-cache folders shared by the conftests.

Every test gets exactly one kind marker (registered in pyproject.toml), chosen in this order:
- an explicit `@pytest.mark.<kind>` (or a module's `pytestmark`) on the test wins;
- `bench`: every test under tests/benchmarks (the benchmark harness and its shared sparc-bench run);
- `e2e`: a test that uses a real export built by sparc-init + sparc-export (E2E_FIXTURES);
- `export`: a test under tests/export that uses one of its fixtures that build ONNX graphs with the
  exporter (EXPORT_FIXTURES);
- `unit`: the rest (the stand-in graphs of tests/runtime/dummy.py count as unit: they build in
  milliseconds).
`slow` (a minute or more) is set by hand on the individual tests. `heavy` (seconds of CPU: a
full-size model built and run, a real sparc-init, training steps) is set here on the tests of
HEAVY_TESTS. `bash scripts/test.sh --fast` runs the unit tests that are neither; the full suite runs
every test.

`--cpu-durations=N` lists the N test phases that took the most CPU seconds (this process and the
subprocesses it waited for): on a shared machine these stay close to a quiet run's, where wall seconds
(`--durations`) grow with the load.
"""

from __future__ import annotations

import resource
import shutil
import time
from pathlib import Path

import pytest

TESTS = Path(__file__).parent
KINDS = ("unit", "export", "e2e", "bench")
BENCH_FOLDERS = frozenset({"benchmarks"})  # top-level folders of tests/ whose every test is `bench`
# Fixtures returning the directory of a real export (sparc-init + sparc-export in subprocesses)
E2E_FIXTURES = frozenset({"tiny_export", "truck_export"})
EXPORT_FOLDER = "export"  # EXPORT_FIXTURES count only for the tests of this folder (their names are generic)
EXPORT_FIXTURES = frozenset(
    {
        "checkpoint",  # the tiny checkpoint that the pipeline tests export
        "export",  # a full sparc-export run (pipeline, INT8)
        "exported",  # full-size and bucket radar graphs
        "overlapping_decoder",
        "radar",  # the radar encoder of another variant
        "custom_model",  # the sparc custom-op graph
    }
)
# Unit tests that `--fast` leaves to the full suite (a test module, or a node id without parameters):
# each takes seconds of CPU, where most unit tests take milliseconds.
HEAVY_TESTS = frozenset(
    {
        "tests/sparc/train/test_trainer.py",  # training steps of a Trainer in nearly every test
        "tests/sparc/train/test_data.py::test_trainer_steps_over_pooled_recordings",
        "tests/sparc/train/test_data.py::test_step_records_name_the_recording_of_their_frame",
        "tests/sparc/train/test_denoising.py::test_resume_applies_a_new_backbone_learning_rate_multiplier",
        "tests/sparc/train/test_denoising.py::test_a_training_step_with_denoising_logs_its_terms",
        "tests/sparc/train/test_overfit.py::test_a_training_step_moves_every_camera_backbone_weight",
        "tests/sparc/test_checkpoint.py::test_full_model_round_trip_reproduces_outputs_bit_exactly",
        "tests/sparc/test_checkpoint.py::test_wrong_variant_checkpoint_names_the_mismatched_keys",
        "tests/sparc/test_cli_init.py::test_seeded_init_is_bit_identical_for_a_seed_and_differs_across_seeds",
        "tests/sparc/test_cli_init.py::test_bn_calibration_keeps_random_resnet101_features_in_fp16_range",
        "tests/sparc/test_cli_init.py::test_sparc_init_same_seed_writes_identical_state_tensors",
    }
)
KINDS_KEY = pytest.StashKey[dict]()  # nodeid -> the kind markers of every collected test
CPU_KEY = pytest.StashKey[list]()  # (cpu s, wall s, phase, nodeid) of every test phase run


def _folder(item: pytest.Item) -> str:
    """The top-level folder of tests/ that holds the test ('' for a test module directly in tests/)."""
    rel = Path(item.path).resolve().relative_to(TESTS.resolve())
    return rel.parts[0] if len(rel.parts) > 1 else ""


def derived_kind(item: pytest.Item) -> str:
    """The kind that the test's folder and fixtures give it (explicit markers aside)."""
    fixtures = set(getattr(item, "fixturenames", ()))
    folder = _folder(item)
    if folder in BENCH_FOLDERS:
        return "bench"
    if fixtures & E2E_FIXTURES:
        return "e2e"
    if folder == EXPORT_FOLDER and fixtures & EXPORT_FIXTURES:
        return "export"
    return "unit"


def kinds_of(item: pytest.Item) -> tuple[str, ...]:
    """The kind markers the test ends up with: its explicit ones, or else the derived one."""
    explicit = tuple(k for k in KINDS if item.get_closest_marker(k) is not None)
    return explicit or (derived_kind(item),)


def is_heavy(item: pytest.Item) -> bool:
    """Whether HEAVY_TESTS names the test or its module."""
    test = item.nodeid.split("[")[0]  # (the node id without the parameters)
    return test in HEAVY_TESTS or test.split("::")[0] in HEAVY_TESTS


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects by the markers set here
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    recorded = config.stash.setdefault(KINDS_KEY, {})
    for item in items:
        kinds = kinds_of(item)
        if not item.get_closest_marker(kinds[0]):
            item.add_marker(kinds[0])
        if is_heavy(item):
            item.add_marker(pytest.mark.heavy)
        recorded[item.nodeid] = kinds


@pytest.fixture(scope="session")
def source_cache(request):
    """`entry(name, key)`: folder KEY (a digest of the sources, sparc.source_key) of pytest's cache folder
    NAME, after removing the folder's entries of other keys (caches of older code)."""

    def entry(name: str, key: str) -> Path:
        root = Path(request.config.cache.mkdir(name))
        for old in root.iterdir():
            if old.name != key:
                shutil.rmtree(old, ignore_errors=True)
        return root / key

    return entry


# --- CPU seconds per test phase (--cpu-durations) ---------------------------------------------------


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--cpu-durations",
        type=int,
        default=0,
        metavar="N",
        help="list the N test phases that took the most CPU seconds (0: none)",
    )


def _cpu_seconds() -> float:
    """User + system seconds of this process and of its children that have been waited for."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _timed(phase: str):
    @pytest.hookimpl(hookwrapper=True)
    def hook(item: pytest.Item):
        cpu, wall = _cpu_seconds(), time.perf_counter()
        yield
        rows = item.config.stash.setdefault(CPU_KEY, [])
        rows.append((_cpu_seconds() - cpu, time.perf_counter() - wall, phase, item.nodeid))

    return hook


pytest_runtest_setup = _timed("setup")
pytest_runtest_call = _timed("call")
pytest_runtest_teardown = _timed("teardown")


def pytest_terminal_summary(terminalreporter, config: pytest.Config) -> None:
    n, rows = config.getoption("--cpu-durations"), sorted(config.stash.get(CPU_KEY, []), reverse=True)
    if n <= 0 or not rows:
        return
    total = sum(r[0] for r in rows)
    terminalreporter.write_sep("=", f"slowest {n} CPU durations (all phases: {total:.1f} CPU s)")
    for cpu, wall, phase, nodeid in rows[:n]:
        terminalreporter.write_line(f"{cpu:7.2f}s cpu {wall:7.2f}s wall {phase:<8} {nodeid}")
