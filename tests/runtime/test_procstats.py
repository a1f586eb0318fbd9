"""`rss_mb` and `open_fds` read the process's own resident memory and descriptors (Linux /proc)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from sparc.runtime.procstats import open_fds, release_free_heap, rss_mb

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


def test_release_free_heap_returns_freed_heap_pages():
    import ctypes

    libc = ctypes.CDLL(None)
    if not hasattr(libc, "malloc_trim"):
        pytest.skip("this C library has no malloc_trim")
    libc.malloc.restype = ctypes.c_void_p
    libc.free.argtypes = [ctypes.c_void_p]
    blocks = [libc.malloc(4000) for _ in range(16000)]  # 64 MB of small heap blocks, below mmap's size
    for b in blocks:
        ctypes.memset(b, 1, 4000)
    pin = libc.malloc(4000)  # keeps the heap's top in use, so free() alone cannot shrink it
    for b in blocks:
        libc.free(b)
    held = rss_mb()
    assert release_free_heap()
    released = held - rss_mb()
    libc.free(pin)
    assert released > 32
