"""The backends' tests keep the OpenVINO check's verdict cache and the warm-up's timing cache in
temporary files, never the user's."""

import pytest

from sparc.runtime.engine.backends import warmup
from sparc.runtime.engine.backends.openvino_check import CACHE_ENV
from sparc.runtime.engine.backends.warmup import TIMING_CACHE_ENV


@pytest.fixture(autouse=True)
def check_cache(tmp_path, monkeypatch):
    path = tmp_path / "openvino_checks.json"
    monkeypatch.setenv(CACHE_ENV, str(path))
    return path


@pytest.fixture(autouse=True)
def timing_cache(tmp_path, monkeypatch):
    path = tmp_path / "timings.json"
    monkeypatch.setenv(TIMING_CACHE_ENV, str(path))
    return path


@pytest.fixture
def export_times(monkeypatch):
    """`best` chooses from the planted records' times, without timing the graphs on this machine (the
    tests of the choice itself; the warm-up has its own in test_warmup.py)."""
    monkeypatch.setattr(warmup, "best_measure", lambda manifest, budget, warm=None: None)


@pytest.fixture(scope="session")
def native_library():
    """The native kernels' extension library of this machine (built once into the per-user cache, then
    reused); the test is skipped with the reason where it cannot be built."""
    from sparc.runtime.engine.backends.native import build

    status = build()
    if not status.ok:
        pytest.skip(f"the native kernels cannot be built here: {status.reason}")
    return status.library
