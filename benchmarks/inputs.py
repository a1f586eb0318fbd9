"""What sparc-bench measures: the export of each variant (--export as given, else built from --checkpoint,
the committed reference checkpoint or a seeded sparc-init one) and the FLOPs/bytes of its graphs."""

from __future__ import annotations

import json
from pathlib import Path

from sparc.benchmarks import flops, matrix, prepare, scaling
from sparc.benchmarks.errors import BenchError
from sparc.config import PRESETS
from sparc.spec import BUCKET_GRAPHS, GRAPH_NAMES, PRECISIONS


def given_exports(items: list[str]) -> dict[str, prepare.ExportInfo]:
    """--export VARIANT=DIR entries as ExportInfo ("validated" when its manifest records a passed validation)."""
    from sparc.runtime.engine.manifest import Manifest, ManifestError

    out = {}
    for item in items:
        variant, path = _pair(item, "--export", "VARIANT=EXPORT_DIR")
        try:
            m = Manifest.load(path)
        except ManifestError as e:
            raise BenchError(f"--export {item}: {e}") from e
        mode = prepare.VALIDATED if m.validation.get("passed") is True else "unvalidated"
        notes, failed = [f"given with --export {item}"], {}
        record = (
            Path(path).parent / "bench_export.json"
        )  # an export sparc-bench built: why precisions are missing
        if record.is_file():
            info = json.loads(record.read_text())
            notes += info.get("notes", [])
            failed = info.get("failed", {})
        ckpt = Path(m.checkpoint.get("path", ""))
        out[variant] = prepare.load_info(variant, Path(path), ckpt, mode, notes, failed)
    return out


def _pair(item: str, option: str, form: str) -> tuple[str, str]:
    variant, sep, value = item.partition("=")
    if not sep or variant not in PRESETS:
        raise BenchError(f"{option} {item!r}: use {form} with VARIANT one of {', '.join(sorted(PRESETS))}")
    return variant, value


# The reference checkpoints a source checkout carries (checkpoints/README.md): each is its variant's
# default at full size; --random-init (or --reduced, or --set) uses a seeded sparc-init checkpoint instead.
REFERENCE_CHECKPOINTS = {
    "tiny": Path(__file__).resolve().parents[1] / "checkpoints" / "tiny-synthetic.safetensors"
}


def reference_checkpoint(variant: str, args) -> Path | None:
    """The committed reference checkpoint of `variant` when it applies (full size, no overrides)."""
    path = REFERENCE_CHECKPOINTS.get(variant)
    if path is None or args.random_init or args.reduced or args.overrides or not path.is_file():
        return None
    return path


def given_checkpoints(items: list[str]) -> dict[str, Path]:
    """--checkpoint VARIANT=CKPT entries; BenchError for a missing file."""
    out = {}
    for item in items:
        variant, path = _pair(item, "--checkpoint", "VARIANT=CKPT")
        if not Path(path).is_file():
            raise BenchError(
                f"--checkpoint {item}: no such file (train one with sparc-train, or leave it out)"
            )
        out[variant] = Path(path).resolve()
    return out


def prepare_exports(
    args, cache: Path, recording: Path, variants: list[str], log, configs: list[matrix.BenchConfig] = ()
) -> dict[str, prepare.ExportInfo]:
    """An export per variant: --export as given, else sparc-export of --checkpoint or a sparc-init
    checkpoint with the graph precisions the configurations need (OpenVINO validation when they use it)."""
    out = given_exports(args.exports)
    ckpts = given_checkpoints(args.checkpoints)
    precisions = matrix.export_precisions(list(configs), PRECISIONS) if configs else ("fp32",)
    backends = ("ort", "openvino") if any(c.worker_backend == "openvino" for c in configs) else ("ort",)
    for v in variants:
        if v in out:
            continue
        ckpt = ckpts.get(v) or reference_checkpoint(v, args)
        if ckpt is None:
            ckpt = prepare.ensure_checkpoint(cache, v, tuple(args.overrides), args.reduced, log=log)
        else:
            log(f"{v}: checkpoint {ckpt}")
        out[v] = prepare.ensure_export(
            cache, v, ckpt, recording, precisions, args.quick_export, log, backends=backends
        )
    return out


def graph_costs(cache: Path, export: prepare.ExportInfo) -> dict[str, dict[int, dict[str, dict]]]:
    """{precision: {radar slots: {graph: {"flops", "bytes_moved", ...}}}} counted from the export's graphs
    (cached by hash): the full-size graphs at max_radar_points, and each radar bucket's graphs at its
    slot count (the camera backbone, which does not depend on the radar, as at full size)."""
    from sparc.runtime.engine.manifest import Manifest

    m = Manifest.load(export.export_dir)
    store = cache / "flops.json"
    known = json.loads(store.read_text()) if store.is_file() else {}
    full = int(m.config.max_radar_points)
    out: dict[str, dict[int, dict[str, dict]]] = {}
    for prec in export.precisions:
        at_full = {g: _cost(known, m.graph_path(g, prec)) for g in GRAPH_NAMES}
        out[prec] = {full: at_full}
        for slots in m.radar_buckets(prec):
            bucket = {g: _cost(known, m.graph_path(g, prec, slots)) for g in BUCKET_GRAPHS}
            out[prec][slots] = {**at_full, **bucket}
    store.write_text(json.dumps(known, indent=1))
    return out


def _cost(known: dict, path: Path) -> dict:
    """The graph's cost from `known` (keyed by file hash), counted and added there when new."""
    from sparc.runtime.engine.manifest import file_sha256

    key = file_sha256(path)
    if "weight_gemm_flops" not in known.get(key, {}):  # new, or counted before that field
        known[key] = scaling.cost_dict(flops.count(str(path)))
    return known[key]
