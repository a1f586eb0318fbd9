"""`--init`: a run's starting weights from a checkpoint of the same variant and architecture.

Configs may differ only in switches the run turns on that add parameters initialised to change nothing
(sparc.config.ADDITIVE_FIELDS); those parameters keep their initial values."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from sparc.checkpoint import CheckpointError, describe_mismatch, load_state_dict_checked, read_checkpoint
from sparc.config import ADDITIVE_FIELDS, SpaRCConfig
from sparc.train.errors import TrainError


@dataclass
class InitWeights:
    """A checkpoint's weights for a run: `added` the name parts (ADDITIVE_FIELDS) of parameters the
    run has and the checkpoint lacks."""

    path: str
    state_dict: dict[str, torch.Tensor]
    added: tuple[str, ...]


def read_init(path: str, cfg: SpaRCConfig) -> InitWeights:
    """The weights at `path` for a run of `cfg`; TrainError when the variant or architecture differs."""
    try:
        ck_cfg, state_dict, _ = read_checkpoint(path)
    except CheckpointError as err:
        raise TrainError(f"--init: {err}") from err
    if ck_cfg.name != cfg.name:
        raise TrainError(
            f"--init {path} is a {ck_cfg.name!r} checkpoint but this run trains "
            f"{cfg.name!r}; pass a {cfg.name!r} checkpoint or --variant {ck_cfg.name}"
        )
    then, now = ck_cfg.architecture(), cfg.architecture()
    diff = sorted(k for k, v in now.items() if then.get(k) != v)
    added = [k for k in diff if k in ADDITIVE_FIELDS and now[k] and not then.get(k)]
    if len(added) < len(diff):
        raise TrainError(
            f"--init {path}: its {ck_cfg.name!r} config differs in {diff} from this run's "
            "(--reduced or model overrides?); train with the checkpoint's config"
        )
    return InitWeights(str(path), state_dict, tuple(ADDITIVE_FIELDS[k] for k in added))


def load_init(model: nn.Module, init: InitWeights) -> None:
    """`init`'s weights into `model`; a key missing outside `init.added`, or an extra one, is a TrainError."""
    try:
        missing, unexpected = load_state_dict_checked(
            model, init.state_dict, strict=not init.added, source=init.path
        )
    except CheckpointError as err:
        raise TrainError(f"--init {init.path}: {err}") from err
    stray = [k for k in missing if not any(part in f".{k}" for part in init.added)]
    if stray or unexpected:
        raise TrainError(
            f"--init {init.path} does not fit the model: {describe_mismatch(stray, unexpected, [])}"
        )
