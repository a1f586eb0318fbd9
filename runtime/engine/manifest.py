"""The export manifest: what `sparc-export` wrote and everything the runtime needs to run it.

`manifest.json` sits at the root of an export directory and is the runtime's only input besides the
graph files. Torch-free and onnx-free (json + hashlib + the spec/config modules).

Schema (format "sparc-export", format_version 1)::

    {
      "format": "sparc-export", "format_version": 1,
      "variant": "tiny", "config": SpaRCConfig.to_dict(),
      "checkpoint": {"path": str, "sha256": str},
      "opset": 18, "ops_mode": "custom" | "standard",
      "custom_ops": [{"domain": "sparc", "name": "KNN", "graphs": ["fusion_decoder", ...],
                      "fallback": "model-local function"}],
      "precisions": {
        "fp32": {"graphs": {graph_name: {"file": relative path, "sha256": str,
                                         "inputs": [TensorSpec.to_dict()], "outputs": [...]}},
                 "kept_fp32": []},
        "fp16": {"graphs": {...}, "kept_fp32": [{"node": str, "op_type": str, "reason": str}],
                 "radar_buckets": {"256": {"radar_encoder": {"file", "sha256", "inputs", "outputs"},
                                           "fusion_decoder": {...}}, "512": {...}}}   # optional
      },
      "validation": {...},   # the exporter's parity report (free-form, see sparc.export.validate)
      "backend_validation": {"openvino": {graph: {"fp32" | "bf16" | "int8": {"passed": bool | None, "ms":
                             float | None, "worst": str, "checks": [...]}}},  # optional: --backends
                             # openvino; passed None: not validated (bf16 on a CPU without native bf16)
                             "ort": {graph: {precision: {"passed", "ms", "worst"}}}},  # CPU, each chain
      "accuracy": {"passed": bool, "split": str, "frames": int, "rows": [{"backend", "precision", "NDS",
                   "mAP", "dNDS", "tolerance", "passed", "per_class_AP", ...}]},  # labelled --validate-data
      "failed_precisions": {"fp16": "why it failed validation"},  # optional: requested, not written
      "tools": {"torch": "2.13.0", "onnx": ..., "onnxruntime": ..., ...},
      "check_data": {graph: {"file": "check/<graph>.npz", "sha256": str, "frame": int}},  # optional
      "export_cpu": "AMD EPYC ... [isa 3f2a...]",  # optional: the CPU the backend timings were taken on
      "best": {graph: {"runner", "precision", "ms", "reason", "candidates": [...]}},  # optional
      "created": ISO-8601 UTC timestamp
    }

`export_cpu` (optional; older exports lack it) names the CPU the `backend_validation` times were measured
on (`backends/openvino_check.cpu_id`: model name and ISA flags), for the reader: `--precision best`
times the candidates on the machine it runs on, that CPU included (`backends/warmup.py`). `best`
(optional) is what `--precision best` chose per graph on the export's CPU among every backend validated
(`backends/choice.py`), also for the reader: the runtime decides again from the records.

`check_data` (optional; older exports lack it): per full-size FP32 graph one validation frame's inputs
and the torch FP32 reference outputs (an .npz of "in.<name>" and "out.<name>" arrays), which the
OpenVINO backend runs at load to check each compiled graph on the CPU it runs on
(`backends/openvino_check.py`).

The graph interfaces are declared once in `sparc.spec`; `Manifest.graph_spec` rebuilds them from the
recorded config and refuses an export whose recorded interface differs (an export made by an older
code version): the fix is always to re-export.

Radar shape buckets (`sparc.spec.BUCKET_GRAPHS` at a few radar slot counts below max_radar_points) are
optional per precision: an export without them (older ones) runs its full-size graphs only.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any

from sparc.config import ConfigError, SpaRCConfig
from sparc.runtime.errors import SparcRuntimeError
from sparc.spec import (
    BUCKET_GRAPHS,
    GRAPH_NAMES,
    PRECISIONS,
    GraphSpec,
    TensorSpec,
    bucket_config,
    graph_specs,
)

FORMAT = "sparc-export"
FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
# A manifest is a few 10 KB of JSON (interfaces, validation records); anything this large is not one.
MAX_MANIFEST_BYTES = 16 << 20
OPS_MODES = ("custom", "standard")
CUSTOM_DOMAIN = "sparc"
# Fields of a TensorSpec that define the interface (doc strings may change without a re-export).
_INTERFACE_FIELDS = ("name", "shape", "dtype", "state", "state_of")


class ManifestError(SparcRuntimeError, ValueError):
    """The export directory or its manifest is missing, malformed or stale; the message says what to do."""


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


_SHA_CACHE: dict[tuple[str, int, int], str] = {}
# Seconds spent hashing graph files in this process (reported as load time by sparc-run).
HASH_SECONDS = [0.0]


def cached_sha256(path: str | os.PathLike) -> str:
    """file_sha256, once per (real path, size, mtime_ns) in this process; the time goes to HASH_SECONDS."""
    st = os.stat(path)
    key = (os.path.realpath(path), st.st_size, st.st_mtime_ns)
    if key not in _SHA_CACHE:
        t0 = time.perf_counter()
        _SHA_CACHE[key] = file_sha256(path)
        HASH_SECONDS[0] += time.perf_counter() - t0
    return _SHA_CACHE[key]


def hash_seconds() -> float:
    """Seconds this process has spent hashing graph files (verify_graph) so far."""
    return HASH_SECONDS[0]


def is_export_dir(path: str | os.PathLike) -> bool:
    """True when `path` holds a manifest.json written by sparc-export (its "format" is FORMAT): the
    marker `sparc-export --force` needs before it replaces a folder."""
    try:
        data = json.loads((Path(path) / MANIFEST_NAME).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(data, dict) and data.get("format") == FORMAT


def _interface(tensors: list[dict]) -> list[tuple]:
    return [tuple(tuple(t.get(k)) if k == "shape" else t.get(k) for k in _INTERFACE_FIELDS) for t in tensors]


def _spec_from_dict(name: str, entry: dict) -> GraphSpec:
    def ts(d: dict) -> TensorSpec:
        return TensorSpec(
            d["name"], tuple(d["shape"]), d["dtype"], d.get("doc", ""), d.get("state"), d.get("state_of")
        )

    return GraphSpec(name, tuple(ts(t) for t in entry["inputs"]), tuple(ts(t) for t in entry["outputs"]))


class Manifest:
    """A loaded, checked `manifest.json` of one export directory (see the module docstring)."""

    def __init__(self, export_dir: str | os.PathLike, data: dict[str, Any]):
        self.export_dir = Path(export_dir)
        self.data = data
        try:
            self.config = SpaRCConfig.from_dict(data["config"])
        except (ConfigError, TypeError, KeyError, ValueError, AttributeError) as e:
            raise ManifestError(
                f"{self.path}: the recorded model config is invalid ({e}); re-export "
                f"the checkpoint with sparc-export"
            ) from e

    @property
    def path(self) -> Path:
        return self.export_dir / MANIFEST_NAME

    @classmethod
    def load(cls, export_dir: str | os.PathLike) -> Manifest:
        """Reads and checks EXPORT_DIR/manifest.json; raises ManifestError with what to do."""
        path = Path(export_dir) / MANIFEST_NAME
        if not path.is_file():
            raise ManifestError(
                f"{path} not found: {export_dir} is not a complete sparc-export directory "
                f"(run `sparc-export CHECKPOINT -o {export_dir}`)"
            )
        if path.stat().st_size > MAX_MANIFEST_BYTES:
            raise ManifestError(
                f"{path} is {path.stat().st_size} bytes, over the bound of {MAX_MANIFEST_BYTES} bytes "
                f"for a manifest (not read); re-export with sparc-export"
            )
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ManifestError(f"{path} is not valid JSON ({e}); re-export with sparc-export") from e
        _check_structure(path, data)
        return cls(export_dir, data)

    # --- recorded facts -------------------------------------------------------------------------
    @property
    def variant(self) -> str:
        return self.data["variant"]

    @property
    def opset(self) -> int:
        return int(self.data["opset"])

    @property
    def ops_mode(self) -> str:
        return self.data["ops_mode"]

    @property
    def precisions(self) -> list[str]:
        """Precisions present in this export, in sparc.spec order."""
        return [p for p in PRECISIONS if p in self.data["precisions"]]

    @property
    def custom_ops(self) -> list[dict]:
        """[{"domain", "name", "graphs", "fallback"}] of the custom ops the graphs contain (empty in
        standard mode)."""
        return list(self.data.get("custom_ops", []))

    @property
    def checkpoint(self) -> dict:
        return dict(self.data.get("checkpoint", {}))

    @property
    def validation(self) -> dict:
        return dict(self.data.get("validation", {}))

    @property
    def accuracy(self) -> dict:
        """NDS/mAP per precision and backend next to torch FP32 (sparc.export.accuracy); empty when the
        validation recording had no annotations."""
        return dict(self.data.get("accuracy", {}))

    def backend_validation(self, backend: str) -> dict:
        """{graph: {precision: {"passed", "ms", "worst", ...}}} recorded for a backend other than ORT
        (`sparc-export --backends openvino`); empty when that backend was not validated."""
        return dict(self.data.get("backend_validation", {}).get(backend, {}))

    @property
    def failed_precisions(self) -> dict[str, str]:
        """{precision: why} of the precisions the export was asked for that failed validation and were
        not written (empty for an export without failures, and for manifests older than this field)."""
        failed = self.data.get("failed_precisions", {})
        return {str(p): str(why) for p, why in failed.items()} if isinstance(failed, dict) else {}

    @property
    def export_cpu(self) -> str | None:
        """The CPU the export timed its graphs on (None for exports older than this field)."""
        cpu = self.data.get("export_cpu")
        return cpu if isinstance(cpu, str) and cpu else None

    @property
    def best(self) -> dict:
        """{graph: {"runner", "precision", "ms", ...}}: `--precision best`'s choice on the export's CPU."""
        best = self.data.get("best", {})
        return dict(best) if isinstance(best, dict) else {}

    @property
    def tools(self) -> dict:
        return dict(self.data.get("tools", {}))

    def check_data(self, graph: str) -> tuple[Path, str] | None:
        """(path, sha256) of `graph`'s stored check frame (inputs and reference outputs, .npz) after
        checking the file against its recorded SHA-256; None when the export stores none (older
        exports). ManifestError when the file is missing, modified or outside the export directory."""
        entry = self.data.get("check_data", {}).get(graph)
        if not entry:
            return None
        path = self._inside(str(entry.get("file", "")), f"the {graph} check data")
        have = cached_sha256(path)
        if have != entry.get("sha256"):
            raise ManifestError(
                f"{path} does not match its SHA-256 in {self.path} (modified or truncated); re-export "
                f"with sparc-export"
            )
        return path, have

    def kept_fp32(self, precision: str) -> list[dict]:
        """[{"node", "op_type", "reason"}] of nodes left in FP32 in a reduced-precision graph."""
        return list(self._precision(precision).get("kept_fp32", []))

    def radar_buckets(self, precision: str) -> tuple[int, ...]:
        """Radar slot counts below max_radar_points that `precision` has bucket graphs for, ascending;
        () for an export without buckets (the full-size graphs run every frame)."""
        return tuple(sorted(int(p) for p in self._precision(precision).get("radar_buckets", {})))

    # --- graphs ---------------------------------------------------------------------------------
    def _precision(self, precision: str) -> dict:
        if precision not in self.data["precisions"]:
            raise ManifestError(
                f"{self.path}: precision {precision!r} was not exported (have "
                f"{self.precisions}); re-export with --precision {precision}"
            )
        return self.data["precisions"][precision]

    def _graph_entry(self, graph: str, precision: str, points: int | None = None) -> dict:
        """The entry of a full-size graph, or (points: a radar bucket's slot count) of a bucket graph."""
        if points is not None and points != self.config.max_radar_points:
            return self._bucket_entry(graph, precision, points)
        graphs = self._precision(precision)["graphs"]
        if graph not in graphs:
            raise ManifestError(f"{self.path}: no {graph!r} graph for {precision} (have {sorted(graphs)})")
        return graphs[graph]

    def _bucket_entry(self, graph: str, precision: str, points: int) -> dict:
        have = self.radar_buckets(precision)
        if points not in have or graph not in BUCKET_GRAPHS:
            raise ManifestError(
                f"{self.path}: no {graph!r} graph with {points} radar slots for {precision} (radar "
                f"buckets {list(have) or 'none'} of {list(BUCKET_GRAPHS)}); re-export with "
                f"sparc-export --radar-buckets {points}"
            )
        return self._precision(precision)["radar_buckets"][str(points)][graph]

    def graph_path(self, graph: str, precision: str, points: int | None = None) -> Path:
        """Absolute path of a graph file (points: of that radar bucket); raises ManifestError if the file
        is missing or its recorded name leaves the export directory (absolute, `..`, a symlink out:
        never opened)."""
        name = self._graph_entry(graph, precision, points)["file"]
        return self._inside(str(name), f"the {graph} ({precision}) graph file")

    def _inside(self, name: str, what: str) -> Path:
        """EXPORT_DIR/name, refused when the name leaves the export directory (absolute, `..`, a
        symlink out: never opened) or the file is missing."""
        path = self.export_dir / str(name)
        parts = str(name).replace("\\", "/").split("/")
        real_dir = os.path.realpath(self.export_dir)
        real = os.path.realpath(path)
        top = self.export_dir / parts[0]
        if len(parts) > 1 and top.is_symlink():  # a linked precision folder (fp32/) is a root of its own
            real_dir = os.path.realpath(top)
        if (
            os.path.isabs(str(name))
            or ".." in parts
            or not (real == real_dir or real.startswith(real_dir.rstrip(os.sep) + os.sep))
        ):
            raise ManifestError(
                f"{self.path}: {what} {name!r} leaves the export directory "
                f"{self.export_dir} (resolves to {real}); not opened. Re-export with sparc-export"
            )
        if not path.is_file():
            raise ManifestError(f"{path} listed in {self.path} is missing; re-export with sparc-export")
        return path

    def recorded_spec(self, graph: str, precision: str, points: int | None = None) -> GraphSpec:
        """The interface exactly as recorded in the manifest."""
        return _spec_from_dict(graph, self._graph_entry(graph, precision, points))

    def graph_spec(self, graph: str, precision: str, points: int | None = None) -> GraphSpec:
        """The graph interface from sparc.spec for the recorded config (points: with that many radar
        slots, a radar bucket), checked against the manifest."""
        entry = self._graph_entry(graph, precision, points)
        cfg = self.config if points is None else bucket_config(self.config, points)
        spec = graph_specs(cfg, precision)[graph]
        for side in ("inputs", "outputs"):
            want = _interface([t.to_dict() for t in getattr(spec, side)])
            have = _interface(entry[side])
            if want != have:
                raise ManifestError(
                    f"{self.path}: the {side} of {graph} ({precision}) recorded at export differ from "
                    f"what this code version declares (sparc.spec): recorded {have}, expected {want}. "
                    f"Re-export the checkpoint with this version of sparc-export."
                )
        return spec

    def graph_specs(self, precision: str) -> dict[str, GraphSpec]:
        return {g: self.graph_spec(g, precision) for g in GRAPH_NAMES}

    def verify_graph(self, graph: str, precision: str, points: int | None = None) -> Path:
        """The graph's path (points: of that radar bucket) after checking its SHA-256 against the
        manifest (hashed once per file per process, cached by (path, size, mtime)); ManifestError naming
        the file on a mismatch."""
        path = self.graph_path(graph, precision, points)
        want = self._graph_entry(graph, precision, points).get("sha256")
        have = cached_sha256(path)
        if have != want:
            raise ManifestError(
                f"{path} does not match its SHA-256 in {self.path} (recorded {str(want)[:16]}..., file "
                f"{have[:16]}...: modified or truncated); refusing to load it. Re-export with sparc-export"
            )
        return path

    def verify_files(self) -> None:
        """Checks that every graph file exists and matches its recorded SHA-256."""
        for precision in self.precisions:
            files = [(g, None) for g in self._precision(precision)["graphs"]]
            files += [(g, p) for p in self.radar_buckets(precision) for g in BUCKET_GRAPHS]
            for graph, points in files:
                path = self.graph_path(graph, precision, points)
                if file_sha256(path) != self._graph_entry(graph, precision, points)["sha256"]:
                    raise ManifestError(
                        f"{path} does not match its SHA-256 in {self.path} (modified or "
                        f"truncated); re-export with sparc-export"
                    )


def _check_structure(path: Path, data: Any) -> None:
    def need(cond: bool, what: str) -> None:
        if not cond:
            raise ManifestError(f"{path}: {what}; re-export with sparc-export")

    need(isinstance(data, dict), "top level is not an object")
    need(data.get("format") == FORMAT, f"format is {data.get('format')!r}, expected {FORMAT!r}")
    need(
        data.get("format_version") == FORMAT_VERSION,
        f"format_version {data.get('format_version')!r} is not supported (this code reads {FORMAT_VERSION})",
    )
    for key in ("variant", "config", "opset", "ops_mode", "precisions"):
        need(key in data, f"missing field {key!r}")
    need(data["ops_mode"] in OPS_MODES, f"ops_mode {data['ops_mode']!r} not in {OPS_MODES}")
    precs = data["precisions"]
    need(
        isinstance(precs, dict) and precs and set(precs) <= set(PRECISIONS),
        f"precisions must be a non-empty subset of {PRECISIONS}",
    )
    for prec, block in precs.items():
        need(
            isinstance(block, dict) and isinstance(block.get("graphs"), dict),
            f"precisions.{prec}.graphs missing",
        )
        need(
            set(block["graphs"]) == set(GRAPH_NAMES),
            f"precisions.{prec} has graphs {sorted(block['graphs'])}, expected {list(GRAPH_NAMES)}",
        )
        for g, entry in block["graphs"].items():
            _check_entry(need, f"precisions.{prec}.graphs.{g}", entry)
        _check_buckets(need, prec, block.get("radar_buckets", {}))


def _check_entry(need, where: str, entry: Any) -> None:
    need(isinstance(entry, dict), f"{where} is not an object")
    for key in ("file", "sha256", "inputs", "outputs"):
        need(key in entry, f"{where} lacks {key!r}")
    for key in ("file", "sha256"):
        need(isinstance(entry[key], str), f"{where}.{key} is not a string")
    for key in ("inputs", "outputs"):
        need(
            isinstance(entry[key], list) and all(isinstance(t, dict) for t in entry[key]),
            f"{where}.{key} is not a list of objects",
        )


def _check_buckets(need, prec: str, buckets: Any) -> None:
    """precisions.<prec>.radar_buckets (optional): {"<slots>": {graph: entry} for BUCKET_GRAPHS}."""
    where = f"precisions.{prec}.radar_buckets"
    need(isinstance(buckets, dict), f"{where} is not an object")
    for points, graphs in buckets.items():
        need(str(points).isdigit() and int(points) > 0, f"{where} key {points!r} is not a slot count")
        need(
            isinstance(graphs, dict) and set(graphs) == set(BUCKET_GRAPHS),
            f"{where}.{points} must hold exactly {list(BUCKET_GRAPHS)}",
        )
        for g, entry in graphs.items():
            _check_entry(need, f"{where}.{points}.{g}", entry)
