"""One generated recording (1 scene x 3 frames plus the faults scene) shared by the generator's tests."""

from __future__ import annotations

import pytest
from nuscenes.nuscenes import NuScenes

from sparc.synth import make_recording

VERSION = "v1.0-mini"


@pytest.fixture(scope="session")
def rec(tmp_path_factory) -> tuple[dict, NuScenes]:
    """(make_recording's summary, the official devkit's view of the recording)."""
    root = tmp_path_factory.mktemp("rec")
    info = make_recording(root, scenes=1, frames=3, seed=0, faults=True, version=VERSION)
    return info, NuScenes(VERSION, str(root), verbose=False)
