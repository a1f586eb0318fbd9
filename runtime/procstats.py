"""What the process holds while it runs: resident memory and open file descriptors (torch-free).

`rss_mb()` is the per-frame report's `rss_mb` (the frame loop reads it once per frame, ~10 us): the
resident set from /proc/self/statm (Linux), else the peak resident set from `resource` (macOS, BSD;
the current size is not available there without psutil). `peak_rss_mb()` is the peak resident set
(the export's and the benchmark workers' reports). `open_fds()` counts /proc/self/fd (the soak
benchmark's descriptor check); None where /proc is absent. `release_free_heap()` hands the C heap's
free pages back to the system (the sessions call it after loading each graph);
`large_blocks_from_system()` makes every large allocation its own mapping, returned when freed (the
export's process, whose sessions allocate and free activations of hundreds of MB).
"""

from __future__ import annotations

import ctypes
import os
import sys

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096
_MB = 2**20


def rss_mb() -> float:
    """The process's resident set in MB (Linux: current; elsewhere: peak); 0.0 when unknown."""
    try:
        with open("/proc/self/statm", "rb") as f:
            resident_pages = int(f.read().split()[1])  # statm: size resident shared text lib data dt
        return resident_pages * _PAGE / _MB
    except (OSError, ValueError, IndexError):
        return peak_rss_mb()


def peak_rss_mb() -> float:
    """The process's peak resident set in MB (`getrusage` ru_maxrss); 0.0 where `resource` is absent."""
    try:
        import resource
    except ImportError:  # Windows
        return 0.0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KB on Linux, bytes on macOS
    return peak / _MB if sys.platform == "darwin" else peak / 1024


def open_fds() -> int | None:
    """Open file descriptors of the process (the listing's own descriptor not counted); None
    without /proc/self/fd."""
    try:
        return len(os.listdir("/proc/self/fd")) - 1
    except OSError:
        return None


def release_free_heap() -> bool:
    """Returns the C heap's free memory to the system (glibc `malloc_trim(0)`): what ONNX Runtime parsed
    and freed while loading a graph otherwise stays resident, since glibc keeps freed heap pages for
    reuse. True when memory was released; False when there was none or the C library (musl, macOS,
    Windows) has no malloc_trim."""
    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError, TypeError):  # TypeError: Windows takes no CDLL(None)
        return False
    return bool(trim(0))


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters (malloc.h)
LARGE_BLOCK = 2**20  # bytes: allocations at least this large get their own mapping


def large_blocks_from_system(threshold: int = LARGE_BLOCK) -> bool:
    """Makes glibc serve every allocation of `threshold` bytes or more from its own mapping, unmapped
    when freed, and trim the heap's top past `threshold` of free space. By default glibc raises its
    mapping threshold to the largest block freed so far (up to 32 MB), so after the first large free
    the activations of a session run come from the heap, whose freed pages stay resident between
    runs. A process-wide setting (no getter to restore it): for processes that own their memory
    policy, such as sparc-export's. True when both were set; False on other C libraries."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):  # TypeError: Windows takes no CDLL(None)
        return False
    return bool(mallopt(M_MMAP_THRESHOLD, int(threshold))) and bool(mallopt(M_TRIM_THRESHOLD, int(threshold)))
