"""A hash of the code that builds and runs an export: the cache key of cached checkpoints and exports.

An export depends on the model (`sparc`), the exporter (`sparc.export`), the runtime it is validated with
and whose manifest/preprocessing it writes (`sparc.runtime`), the geometry (`sparc.calib`) and the
generated validation recording (`sparc.synth`); a change in any of them must rebuild a cached export.
The packages are located through the import system (each package's search locations), never by folder
path, so an editable and a regular install hash the same files. Torch-free; it imports none of the
packages it hashes (only their parent `sparc`).
"""

from __future__ import annotations

import hashlib
import importlib.util
from pathlib import Path

EXPORT_PACKAGES = ("sparc", "sparc.export", "sparc.runtime", "sparc.calib", "sparc.synth")


def package_sources(packages: tuple[str, ...] = EXPORT_PACKAGES) -> list[tuple[str, Path]]:
    """(name, file) of every .py file of `packages`, named `package:relative/path.py`, sorted by name.

    A file inside a nested package's folder (e.g. sparc/export/ in a regular install) is listed once,
    under the most specific package that holds it."""
    roots = []
    for name in packages:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.submodule_search_locations:
            raise ModuleNotFoundError(
                f"{name} is not an installed package; install the project (pip install -e .)"
            )
        roots += [(name, Path(loc).resolve()) for loc in spec.submodule_search_locations]
    claimed: dict[Path, str] = {}
    for name, root in sorted(roots, key=lambda r: len(r[1].parts), reverse=True):  # deepest first
        for path in root.rglob("*.py"):
            claimed.setdefault(path.resolve(), f"{name}:{path.relative_to(root).as_posix()}")
    return sorted(((label, path) for path, label in claimed.items()), key=lambda item: item[0])


def source_key(extra: object = "", packages: tuple[str, ...] = EXPORT_PACKAGES, length: int = 16) -> str:
    """Hex digest (`length` characters) of `repr(extra)` and every source file of `packages`."""
    h = hashlib.sha256(repr(extra).encode())
    for label, path in package_sources(packages):
        h.update(label.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:length]
