"""Builds the sparc OpenVINO extension library (this folder's C++ sources) on the machine that runs it.

The library is compiled against the installed `openvino` wheel's own headers and CMake config
(`openvino.utils.get_cmake_path()`) with `-march=native`, so it is built per machine: into a per-user
cache folder keyed by the OpenVINO version, the CPU's ISA flags and a hash of the sources
(`$SPARC_KERNEL_CACHE`, else `kernels/` in the per-user cache folder, `sparc.runtime.user_cache`:
`$SPARC_CACHE_DIR/kernels`, `$XDG_CACHE_HOME/sparc/kernels` or `~/.cache/sparc/kernels`). A build needs
cmake and a C++ compiler; without them, or when the build fails, the caller gets a `NativeStatus` with
the reason (the failed build's log is kept beside it and the build is not retried until the sources,
OpenVINO or the CPU change, or `sparc-build-kernels --force`). Nothing here raises for a missing tool:
the graphs run on their fallbacks without the library.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from sparc.runtime.user_cache import user_cache_path

SOURCES = Path(__file__).resolve().parent  # CMakeLists.txt and the C++ sources
SOURCE_GLOBS = ("CMakeLists.txt", "*.cpp", "*.hpp")
LIBRARY = "libsparc_ov_kernels.so"  # the CMake target's file name
FAILED = "failed.log"  # a failed build's log, in its key's folder: no retry without --force
CACHE_ENV = "SPARC_KERNEL_CACHE"  # folder overriding the per-user kernel cache
CACHE_FOLDER = "kernels"  # in the per-user cache folder (sparc.runtime.user_cache)
# ISA flags the compiled code depends on (-march=native): the cache key's CPU part
ISA_FLAGS = ("avx", "avx2", "fma", "f16c", "avx512f", "avx512bw", "avx512vl", "avx512_bf16", "amx_bf16")
BUILD_TIMEOUT_S = 600  # configure + compile, each


@dataclass(frozen=True)
class NativeStatus:
    """Whether the extension library is there, and why (what describe() and the reports print)."""

    library: Path | None  # the built library; None: the ops run on their fallbacks
    reason: str  # "built now", "cached", or why there is no library and what to do

    @property
    def ok(self) -> bool:
        return self.library is not None

    def describe(self) -> str:
        if self.ok:
            return f"native kernel ({self.library.name}, {self.reason}: {self.library})"
        return f"fallback: {self.reason}"


def cache_root() -> Path:
    return user_cache_path(CACHE_FOLDER, env=CACHE_ENV)


def cpu_flags() -> tuple[str, ...]:
    """The ISA_FLAGS this CPU has (from /proc/cpuinfo; empty where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ()
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    have = set(line.partition(":")[2].split())
    return tuple(f for f in ISA_FLAGS if f in have)


def source_hash() -> str:
    h = hashlib.sha256()
    for pattern in SOURCE_GLOBS:
        for f in sorted(SOURCES.glob(pattern)):
            h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:12]


def cache_key(ov_version: str) -> str:
    """ov<version>-<ISA flags hash>-<sources hash>: one folder per build that can differ."""
    release = ov_version.split("-")[0]  # "2026.5.1-23908-..." -> "2026.5.1"
    isa = hashlib.sha256(",".join(cpu_flags()).encode()).hexdigest()[:8]
    return f"ov{release}-{isa}-{source_hash()}"


def missing_tools() -> list[str]:
    """The build tools not on PATH (cmake, a C++ compiler)."""
    missing = [] if shutil.which("cmake") else ["cmake"]
    cxx = os.environ.get("CXX") or "c++"
    if not (shutil.which(cxx) or shutil.which("g++") or shutil.which("clang++")):
        missing.append("a C++ compiler (g++ or clang++)")
    return missing


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """One build per key at a time across processes (the others wait, then find the library)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _compile(out: Path, log: Path) -> None:
    """cmake configure + build into a temporary folder; the library lands at `out` (atomic rename)."""
    import openvino.utils

    with tempfile.TemporaryDirectory(dir=out.parent) as tmp, open(log, "w") as fh:
        configure = [
            "cmake",
            "-S",
            str(SOURCES),
            "-B",
            tmp,
            f"-DOpenVINO_DIR={openvino.utils.get_cmake_path()}",
        ]
        for cmd in (configure, ["cmake", "--build", tmp, "--config", "Release"]):
            fh.write("$ " + " ".join(cmd) + "\n")
            fh.flush()
            subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, check=True, timeout=BUILD_TIMEOUT_S)
        os.replace(Path(tmp) / LIBRARY, out)


def cached() -> NativeStatus | None:
    """The library already built for this machine, else None (never builds)."""
    import openvino

    lib = cache_root() / cache_key(openvino.__version__) / LIBRARY
    return NativeStatus(lib, "cached") if lib.is_file() else None


def build(force: bool = False, verbose: bool = False) -> NativeStatus:
    """The library for this machine: cached, built now, or the reason there is none."""
    import openvino

    folder = cache_root() / cache_key(openvino.__version__)
    lib, failed = folder / LIBRARY, folder / FAILED
    if lib.is_file() and not force:
        return NativeStatus(lib, "cached")
    if failed.is_file() and not force:
        return NativeStatus(
            None, f"its build failed before (log: {failed}); fix it, then sparc-build-kernels --force"
        )
    missing = missing_tools()
    if missing:
        return NativeStatus(
            None, f"no {' and no '.join(missing)} on PATH: install them, then sparc-build-kernels"
        )
    with _locked(folder):
        if lib.is_file() and not force:
            return NativeStatus(lib, "cached")
        if verbose:
            print(
                f"building the sparc OpenVINO kernels into {folder} (once, about a minute)", file=sys.stderr
            )
        log = folder / "build.log"
        try:
            _compile(lib, log)
        except (subprocess.SubprocessError, OSError) as e:
            failed.write_text((log.read_text() if log.is_file() else "") + f"\n{e}\n")
            return NativeStatus(None, f"the build failed ({e}; log: {failed})")
        failed.unlink(missing_ok=True)
    return NativeStatus(lib, "built now")
