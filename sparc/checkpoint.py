"""SpaRC checkpoints: one file holding the model config and its weights.

Two containers, chosen by the file suffix when saving and by the file's content when reading:
- torch (`.pt`, `.pth`, anything else): `torch.save` of
  {"format": "sparc-checkpoint", "format_version": 1, "config": cfg.to_dict(), "state_dict": {...},
  "meta": {...}}, read back ONLY with `torch.load(weights_only=True)`, so a file carrying pickled
  Python objects is refused without running them;
- safetensors (`.safetensors`): the tensors, with {"format", "format_version", "config", "meta"} as
  one JSON string under the header metadata key "sparc".

Both are byte-reproducible: the same config, weights and meta give the same file and sha256.

`meta` is free-form JSON (seed, origin, training notes); `checkpoint_sha256` is what an export
manifest records to tie graphs to the checkpoint they came from.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from pathlib import Path
from typing import Any

import torch
from torch import nn

from sparc.atomic import atomic_path
from sparc.config import ConfigError, SpaRCConfig
from sparc.errors import ModelError

FORMAT = "sparc-checkpoint"
FORMAT_VERSION = 1
_ZIP_MAGIC = b"PK\x03\x04"
_LIST_LIMIT = 10
_ST_KEY = "sparc"  # the safetensors metadata entry holding format, version, config and meta as JSON


class CheckpointError(ModelError, RuntimeError):
    """A checkpoint cannot be read or does not fit the model; the message says what to do."""


# ----------------------------------------------------------------------------------------------- writing
def save_checkpoint(
    path: str | os.PathLike,
    cfg: SpaRCConfig,
    state_dict: dict[str, torch.Tensor],
    meta: dict[str, Any] | None = None,
) -> Path:
    """Write config + weights to `path` (safetensors if it ends in `.safetensors`, else torch.save).

    The file is written next to its destination and renamed into place, so an interrupted save
    never leaves a half-written checkpoint under the final name. Returns the path.
    """
    path = Path(path)
    tensors = _plain_state_dict(state_dict)
    meta = _json_meta(meta)
    with atomic_path(path) as tmp:
        if _is_safetensors_name(path):
            _save_safetensors(tmp, cfg, tensors, meta)
        else:
            payload = {
                "format": FORMAT,
                "format_version": FORMAT_VERSION,
                "config": cfg.to_dict(),
                "state_dict": tensors,
                "meta": meta,
            }
            with tmp.open("wb") as f:  # a file object: the zip's record prefix is then "archive", not
                torch.save(payload, f)  # the (random) temporary file name, so bytes are reproducible
    return path


def save_model(path: str | os.PathLike, model: nn.Module, meta: dict[str, Any] | None = None) -> Path:
    """`save_checkpoint` of a SpaRC model (its `cfg` and `state_dict()`)."""
    return save_checkpoint(path, model.cfg, model.state_dict(), meta)


def _plain_state_dict(state_dict: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Detached, contiguous CPU copies (safetensors needs them; shared storage is not allowed)."""
    out = {}
    for k, v in state_dict.items():
        if not isinstance(k, str) or not isinstance(v, torch.Tensor):
            raise CheckpointError(
                f"state_dict entry {k!r} is a {type(v).__name__}; only str -> Tensor "
                "entries can be saved (pass model.state_dict())"
            )
        out[k] = v.detach().to("cpu").contiguous().clone()
    return out


def _json_meta(meta: dict[str, Any] | None) -> dict[str, Any]:
    """meta must be plain JSON so both containers (and weights_only loading) can hold it."""
    meta = {} if meta is None else dict(meta)
    try:
        return json.loads(json.dumps(meta))
    except (TypeError, ValueError) as e:
        raise CheckpointError(
            f"meta must be JSON-serialisable (str, numbers, bool, None, lists, dicts): {e}"
        ) from None


def _save_safetensors(
    path: Path, cfg: SpaRCConfig, tensors: dict[str, torch.Tensor], meta: dict[str, Any]
) -> None:
    from safetensors.torch import save_file

    # One metadata entry: safetensors writes the metadata map in hash order, so several entries would
    # make the file bytes (and the checkpoint sha256) differ from run to run.
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "config": cfg.to_dict(), "meta": meta}
    save_file(tensors, str(path), metadata={_ST_KEY: json.dumps(header)})


def _is_safetensors_name(path: Path) -> bool:
    return path.suffix.lower() == ".safetensors"


# ----------------------------------------------------------------------------------------------- reading
def read_checkpoint(path: str | os.PathLike) -> tuple[SpaRCConfig, dict[str, torch.Tensor], dict[str, Any]]:
    """(config, state_dict, meta) of a checkpoint; raises CheckpointError saying what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"{path}: checkpoint file not found; check the path "
            "(create a random-init one with `sparc-init --variant tiny -o tiny.pt`)"
        )
    with path.open("rb") as f:
        head = f.read(16)
    if not head:
        raise CheckpointError(f"{path}: the file is empty (an interrupted copy or save?); copy it again")
    if _looks_like_safetensors(head):
        payload = _read_safetensors(path)
    else:
        payload = _read_torch(path, head)
    return _unpack(path, payload)


def _looks_like_safetensors(head: bytes) -> bool:
    """safetensors: 8-byte little-endian header length, then the JSON header starting with '{'."""
    return len(head) >= 9 and head[8:9] == b"{" and 0 < int.from_bytes(head[:8], "little") < 1 << 30


def _read_torch(path: Path, head: bytes) -> dict[str, Any]:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        if "weights only" in str(e).lower():
            raise CheckpointError(
                f"{path}: refused: the file contains pickled Python objects other than tensors and plain "
                "containers, and loading it could run arbitrary code (it was not executed). If you trust "
                "its origin, re-save only its tensors as a sparc checkpoint (sparc.checkpoint.save_checkpoint)"
            ) from None
        raise CheckpointError(f"{path}: not a readable torch file ({e}); it may be corrupted") from None
    except Exception as e:  # miniz/zip errors, EOF, unknown record keys
        what = (
            "corrupted or truncated (an interrupted download or copy?); copy it again and compare its sha256"
            if head.startswith(_ZIP_MAGIC)
            else "not a torch or safetensors checkpoint"
        )
        raise CheckpointError(f"{path}: {what} ({type(e).__name__}: {str(e)[:200]})") from None
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: not a sparc checkpoint (holds a {type(obj).__name__}, not a dict)")
    return obj


def _read_safetensors(path: Path) -> dict[str, Any]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file, safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            header = dict(f.metadata() or {})
        tensors = load_file(str(path), device="cpu")
    except (SafetensorError, OSError) as e:
        raise CheckpointError(
            f"{path}: corrupted or truncated safetensors file ({e}); copy it again and compare its sha256"
        ) from None
    if _ST_KEY not in header:
        return {"state_dict": tensors}  # a plain safetensors file; _unpack says it is not ours
    try:
        payload = json.loads(header[_ST_KEY])
    except ValueError as e:
        raise CheckpointError(f"{path}: safetensors metadata {_ST_KEY!r} is not valid JSON ({e})") from None
    if not isinstance(payload, dict):
        raise CheckpointError(f"{path}: safetensors metadata {_ST_KEY!r} is not a JSON object")
    return {**payload, "state_dict": tensors}


def _unpack(path: Path, obj: dict[str, Any]) -> tuple[SpaRCConfig, dict[str, torch.Tensor], dict[str, Any]]:
    if obj.get("format") != FORMAT:
        hint = (
            " (it looks like a bare state_dict: ImageNet ResNet weights load with "
            "sparc.pretrained.load_torchvision_resnet)"
            if _is_tensor_dict(obj)
            else ""
        )
        raise CheckpointError(
            f"{path}: not a sparc checkpoint: no format={FORMAT!r} marker{hint}; "
            "write checkpoints with sparc.checkpoint.save_checkpoint or sparc-init"
        )
    version = obj.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION or version < 1:
        raise CheckpointError(
            f"{path}: checkpoint format_version={version!r}; this sparc reads version "
            f"{FORMAT_VERSION} (a newer version needs a newer sparc)"
        )
    if not isinstance(obj.get("config"), dict):
        raise CheckpointError(f"{path}: the checkpoint has no config dict; re-save it with save_checkpoint")
    try:
        cfg = SpaRCConfig.from_dict(obj["config"])
    except (ConfigError, TypeError) as e:
        raise CheckpointError(f"{path}: the stored config is not valid for this sparc: {e}") from None
    state_dict = obj.get("state_dict")
    if not _is_tensor_dict(state_dict):
        raise CheckpointError(f"{path}: the checkpoint's state_dict is not a dict of str -> Tensor")
    meta = obj.get("meta") or {}
    return cfg, dict(state_dict), dict(meta) if isinstance(meta, dict) else {"meta": meta}


def _is_tensor_dict(obj: Any) -> bool:
    return isinstance(obj, dict) and all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in obj.items()
    )


# ------------------------------------------------------------------------------------- matching a model
def state_dict_mismatch(
    expected: dict[str, torch.Tensor], given: dict[str, torch.Tensor]
) -> tuple[list[str], list[str], list[tuple[str, tuple, tuple]]]:
    """(missing keys, unexpected keys, [(key, expected shape, given shape)]) of `given` vs `expected`."""
    missing = [k for k in expected if k not in given]
    unexpected = [k for k in given if k not in expected]
    shapes = [
        (k, tuple(v.shape), tuple(given[k].shape))
        for k, v in expected.items()
        if k in given and tuple(v.shape) != tuple(given[k].shape)
    ]
    return missing, unexpected, shapes


def describe_mismatch(
    missing: list[str], unexpected: list[str], shapes: list[tuple[str, tuple, tuple]]
) -> str:
    """Human-readable listing: the first ~10 of each kind by name, plus counts."""
    parts = []
    for label, items in (("missing", missing), ("unexpected", unexpected)):
        if items:
            more = f", ... (+{len(items) - _LIST_LIMIT} more)" if len(items) > _LIST_LIMIT else ""
            parts.append(f"{len(items)} {label} keys: {', '.join(items[:_LIST_LIMIT])}{more}")
    if shapes:
        shown = ", ".join(f"{k} (model {e}, checkpoint {g})" for k, e, g in shapes[:_LIST_LIMIT])
        more = f", ... (+{len(shapes) - _LIST_LIMIT} more)" if len(shapes) > _LIST_LIMIT else ""
        parts.append(f"{len(shapes)} shape mismatches: {shown}{more}")
    return "; ".join(parts)


def load_state_dict_checked(
    module: nn.Module, state_dict: dict[str, torch.Tensor], strict: bool = True, source: str = "checkpoint"
) -> tuple[list[str], list[str]]:
    """Load `state_dict` into `module`, raising CheckpointError with a key listing on a mismatch.

    Shape mismatches always raise; missing/unexpected keys raise when `strict`, else they are
    skipped and returned as (missing, unexpected).
    """
    missing, unexpected, shapes = state_dict_mismatch(module.state_dict(), state_dict)
    if shapes or (strict and (missing or unexpected)):
        raise CheckpointError(
            f"{source} does not fit the model: {describe_mismatch(missing, unexpected, shapes)}"
            "; was it written for another variant or config?"
        )
    module.load_state_dict({k: v for k, v in state_dict.items() if k not in unexpected}, strict=False)
    return missing, unexpected


def load_model(path: str | os.PathLike, expect_variant: str | None = None, strict: bool = True):
    """A SpaRC model (eval mode) built from the checkpoint's config with its weights loaded.

    `expect_variant`: the preset name the caller requires (e.g. "tiny"); a checkpoint of another
    variant is refused. `strict=False` tolerates missing/unexpected keys (never shape mismatches).
    """
    cfg, state_dict, _meta = read_checkpoint(path)
    if expect_variant is not None and cfg.name != expect_variant:
        raise CheckpointError(
            f"{path}: checkpoint is variant {cfg.name!r}, expected {expect_variant!r}; "
            f"pass the {expect_variant!r} checkpoint or drop the variant requirement"
        )
    from sparc.model import build_model

    model = build_model(cfg)
    load_state_dict_checked(model, state_dict, strict=strict, source=str(path))
    return model.eval()


def checkpoint_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of the checkpoint file's bytes (recorded in export manifests)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found; check the path")
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
