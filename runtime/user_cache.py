"""The per-user cache of SpaRC: where its files live, and one small JSON file of keyed entries.

Folder: `$SPARC_CACHE_DIR` when set, else `$XDG_CACHE_HOME/sparc`, else `~/.cache/sparc`. Each cache
may also have a variable of its own naming its file or folder outright, which wins over the folder:
`SPARC_TIMING_CACHE` (the warm-up's times, `timings.json`), `SPARC_OPENVINO_CHECK_CACHE` (the OpenVINO
check's verdicts, `openvino_checks.json`) and `SPARC_KERNEL_CACHE` (the native kernels' builds,
`kernels/`).

`JsonCache` is what the JSON caches share: {key: entry} in one file, written atomically after each
`put`, its keys prefixed with the cache's version so that a change of what an entry means only needs a
new version. A missing file starts empty; an unreadable or corrupt one logs a warning and starts empty
(the next `put` replaces it); a file that cannot be written keeps its entries in this process only, so
a read-only cache only costs the work again. Torch-free, base floor.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import re
from pathlib import Path

from sparc.atomic import atomic_write

log = logging.getLogger(__name__)

CACHE_DIR_ENV = "SPARC_CACHE_DIR"  # folder of every sparc cache (replaces $XDG_CACHE_HOME/sparc)
XDG_CACHE_ENV = "XDG_CACHE_HOME"  # the user's cache root (default ~/.cache)
APP_FOLDER = "sparc"  # sparc's folder under the user's cache root
STORED_AT = "stored"  # the entry field put() adds: when it was written (UTC, ISO 8601)
_VERSIONED = re.compile(r"v\d+ \| ")  # the prefix of a stored key: "v<version> | "


def user_cache_path(*parts: str, env: str | None = None) -> Path:
    """`parts` under the per-user cache folder; `env`: a variable that, when set, is the path itself."""
    if env and os.environ.get(env):
        return Path(os.environ[env])
    if os.environ.get(CACHE_DIR_ENV):
        return Path(os.environ[CACHE_DIR_ENV], *parts)
    root = os.environ.get(XDG_CACHE_ENV) or Path.home() / ".cache"
    return Path(root, APP_FOLDER, *parts)


class JsonCache:
    """{key: entry dict} in one JSON file, read once at construction and written after each put."""

    def __init__(self, path: str | os.PathLike, version: int):
        self.path = Path(path)
        self.version = version  # bump when an entry's meaning changes: older entries are not read
        self.entries = self._read()

    def _read(self) -> dict:
        """The file's versioned entries (every version's); {} when it is missing, unreadable or corrupt."""
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return {}
        except OSError as e:
            return self._start_empty(f"cannot be read: {e}")
        try:
            data = json.loads(text)
        except ValueError as e:
            return self._start_empty(f"is not JSON: {e}")
        if not isinstance(data, dict):
            return self._start_empty("is not a JSON object")
        return {k: v for k, v in data.items() if _VERSIONED.match(k) and isinstance(v, dict)}

    def _start_empty(self, why: str) -> dict:
        log.warning("cache %s %s: starting empty (the next entry replaces the file)", self.path, why)
        return {}

    def _stored_key(self, key: str) -> str:
        return f"v{self.version} | {key}"

    def get(self, key: str) -> dict | None:
        """The entry stored under `key` at this cache's version, or None."""
        return self.entries.get(self._stored_key(key))

    def put(self, key: str, entry: dict) -> None:
        """Stores `entry` (JSON-serialisable) under `key` with the time it was stored, and writes the file."""
        now = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        self.entries[self._stored_key(key)] = {**entry, STORED_AT: now}
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(self.path, json.dumps(self.entries, indent=1, sort_keys=True) + "\n")
        except OSError:
            pass  # a read-only cache costs the work again next time, nothing else
