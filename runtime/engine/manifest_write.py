"""Writes an export's manifest.json (`write_manifest`): the graph files with their hashes and
interfaces, the config, the validation records and the radar buckets, in the layout
`sparc.runtime.engine.manifest` documents and `Manifest` reads (and checks: a written manifest is
loaded back before it replaces the old one)."""

from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path

from sparc.atomic import atomic_write
from sparc.config import SpaRCConfig
from sparc.runtime.engine.manifest import (
    FORMAT,
    FORMAT_VERSION,
    MANIFEST_NAME,
    OPS_MODES,
    ManifestError,
    file_sha256,
)
from sparc.spec import BUCKET_GRAPHS, GRAPH_NAMES, PRECISIONS, GraphSpec, bucket_config, graph_specs


def graph_entry(export_dir: str | os.PathLike, file: str, spec: GraphSpec) -> dict:
    """The manifest entry of one written graph file (relative path, hash, interface)."""
    return {
        "file": str(file),
        "sha256": file_sha256(Path(export_dir) / file),
        "inputs": [t.to_dict() for t in spec.inputs],
        "outputs": [t.to_dict() for t in spec.outputs],
    }


def write_manifest(
    export_dir: str | os.PathLike,
    *,
    cfg: SpaRCConfig,
    graph_files: dict[str, dict[str, str]],
    checkpoint_path: str = "",
    checkpoint_sha256: str = "",
    opset: int = 18,
    ops_mode: str = "custom",
    custom_ops: list[dict] | None = None,
    kept_fp32: dict[str, list[dict]] | None = None,
    validation: dict | None = None,
    backend_validation: dict | None = None,
    tools: dict | None = None,
    accuracy: dict | None = None,
    created: str | None = None,
    radar_buckets: dict[str, dict[int, dict[str, str]]] | None = None,
    check_data: dict[str, dict] | None = None,
    failed_precisions: dict[str, str] | None = None,
    export_cpu: str | None = None,
) -> Path:
    """Writes EXPORT_DIR/manifest.json atomically and returns its path.

    graph_files: {precision: {graph_name: file path relative to export_dir}}; the files must exist
    (their SHA-256 is recorded) and their interfaces are taken from sparc.spec for `cfg`.
    kept_fp32: {precision: [{"node", "op_type", "reason"}]}.
    backend_validation: {backend: {graph: {precision: record}}} (see Manifest.backend_validation).
    radar_buckets: {precision: {slots: {graph: file}}} of the BUCKET_GRAPHS exported with fewer radar
    slots; their interfaces are sparc.spec's for `cfg` with max_radar_points = slots.
    check_data: {graph: {"file", "sha256", "frame"}} of the stored check frames (Manifest.check_data).
    failed_precisions: {precision: why} of requested precisions that failed validation (no graphs).
    export_cpu: the CPU the backend_validation times were taken on (`best` is added by sparc-export's
    record step, from the manifest written here).
    """
    if ops_mode not in OPS_MODES:
        raise ManifestError(f"ops_mode={ops_mode!r}: use one of {OPS_MODES}")
    precisions = {}
    for prec in PRECISIONS:
        if prec not in graph_files:
            continue
        specs = graph_specs(cfg, prec)
        precisions[prec] = {
            "graphs": {g: graph_entry(export_dir, graph_files[prec][g], specs[g]) for g in GRAPH_NAMES},
            "kept_fp32": list((kept_fp32 or {}).get(prec, [])),
        }
        buckets = (radar_buckets or {}).get(prec)
        if buckets:
            precisions[prec]["radar_buckets"] = _bucket_entries(export_dir, cfg, prec, buckets)
    if not precisions:
        raise ManifestError(f"graph_files names no known precision (use {PRECISIONS})")
    data = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "variant": cfg.name,
        "config": cfg.to_dict(),
        "checkpoint": {"path": str(checkpoint_path), "sha256": checkpoint_sha256},
        "opset": int(opset),
        "ops_mode": ops_mode,
        "custom_ops": list(custom_ops or []),
        "precisions": precisions,
        "validation": validation or {},
        "backend_validation": backend_validation or {},
        "accuracy": accuracy or {},
        "failed_precisions": dict(failed_precisions or {}),
        "tools": tools or {},
        **({"check_data": check_data} if check_data else {}),
        **({"export_cpu": export_cpu} if export_cpu else {}),
        "created": created or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    path = Path(export_dir) / MANIFEST_NAME
    atomic_write(path, json.dumps(data, indent=2, sort_keys=False) + "\n")
    return path


def _bucket_entries(export_dir, cfg: SpaRCConfig, prec: str, buckets: dict[int, dict[str, str]]) -> dict:
    """{"<slots>": {graph: graph_entry}} of one precision's radar buckets, ascending."""
    out = {}
    for points, files in sorted((int(p), f) for p, f in buckets.items()):
        specs = graph_specs(bucket_config(cfg, points), prec)
        out[str(points)] = {g: graph_entry(export_dir, files[g], specs[g]) for g in BUCKET_GRAPHS}
    return out
