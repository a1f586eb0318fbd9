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


HEAP_PROBE = """
import ctypes, sys, threading
from sparc.runtime.procstats import large_blocks_from_system, rss_mb
if sys.argv[1] == "on":
    assert large_blocks_from_system()
libc = ctypes.CDLL(None)
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = [ctypes.c_void_p]
MB, released = 2**20, []


def run():  # in a thread of its own, as a session's worker: its own glibc arena
    first = libc.malloc(24 * MB)  # mapped on its own; freeing it raises glibc's default threshold
    ctypes.memset(first, 1, 24 * MB)
    libc.free(first)
    blocks = [libc.malloc(4 * MB) for _ in range(16)]  # 64 MB in blocks below the raised threshold
    for b in blocks:
        ctypes.memset(b, 1, 4 * MB)
    pin = libc.malloc(4000)  # keeps the arena's top in use
    ctypes.memset(pin, 1, 4000)
    held = rss_mb()
    for b in blocks:
        libc.free(b)
    released.append(held - rss_mb())


worker = threading.Thread(target=run)
worker.start()
worker.join()
print(released[0])
"""


@pytest.mark.parametrize("policy, released", [("off", False), ("on", True)])
def test_large_blocks_from_system_returns_freed_large_blocks_at_once(policy, released):
    import ctypes
    import subprocess
    import sys

    if not hasattr(ctypes.CDLL(None), "mallopt"):
        pytest.skip("this C library has no mallopt")
    out = subprocess.run(
        [sys.executable, "-c", HEAP_PROBE, policy], capture_output=True, text=True, check=True
    )
    assert (float(out.stdout) > 48) is released, out.stdout
