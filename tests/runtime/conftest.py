"""Shared fixtures of the runtime tests: stand-in graphs (dummy.py) and one real tiny export."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

_HERE = Path(__file__).parent


def _load_dummy():
    name = "sparc_runtime_test_dummy"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, _HERE / "dummy.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


@pytest.fixture(scope="session")
def dummy():
    """The stand-in graphs/frames/preprocessors module (tests/runtime/dummy.py)."""
    return _load_dummy()


@pytest.fixture(scope="session")
def dummy_export(dummy, tmp_path_factory):
    """An export directory with the stand-in graphs and a manifest (fp32)."""
    return dummy.write_dummy_export(tmp_path_factory.mktemp("dummy_export"))


@pytest.fixture(scope="session")
def small_recording(tmp_path_factory):
    """A generated nuScenes-format recording: 2 scenes x 3 frames plus the faults scene (3 frames)."""
    from sparc.runtime.sources.synthetic import make_recording

    root = tmp_path_factory.mktemp("recording")
    make_recording(root, scenes=2, frames=3, seed=0, faults=True)
    return root
