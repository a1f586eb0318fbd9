"""`rss_mb` and `open_fds` read the process's own resident memory and descriptors (Linux /proc)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from sparc.runtime.procstats import open_fds, rss_mb

pytestmark = pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs Linux /proc")


def test_rss_mb_grows_by_a_touched_allocation():
    before = rss_mb()
    block = np.ones(64 * 2**20, np.uint8)  # 64 MB, every page written
    grown = rss_mb() - before
    del block
    assert before > 0 and 48 < grown < 96


def test_open_fds_counts_a_newly_opened_file(tmp_path):
    n = open_fds()
    with open(tmp_path / "held", "w"):
        assert open_fds() == n + 1
    assert open_fds() == n
