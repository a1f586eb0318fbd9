"""What the process holds while it runs: resident memory and open file descriptors (torch-free).

`rss_mb()` is the per-frame report's `rss_mb` (the frame loop reads it once per frame, ~10 us): the
resident set from /proc/self/statm (Linux), else the peak resident set from `resource` (macOS, BSD;
the current size is not available there without psutil). `open_fds()` counts /proc/self/fd (the soak
benchmark's descriptor check); None where /proc is absent.
"""

from __future__ import annotations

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
        return _peak_rss_mb()


def _peak_rss_mb() -> float:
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
