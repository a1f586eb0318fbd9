"""Loading published ImageNet weights into the camera backbone.

torchvision's ResNet checkpoints (e.g. `resnet50-0676ba61.pth`, `resnet18-f37072fd.pth`) use the same
parameter names as `sparc.modules.resnet.ResNet`; this module drops their classifier (`fc.*`), strips
common wrapper prefixes (`module.`), checks every key and shape and loads the rest.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from sparc.checkpoint import CheckpointError, load_state_dict_checked
from sparc.modules.resnet import ResNet

_DROPPED_PREFIXES = ("fc.",)  # ImageNet classifier: no place in a detector
_WRAPPER_PREFIXES = ("module.",)  # DataParallel / DDP wrappers


@dataclass
class PretrainedReport:
    """What `load_torchvision_resnet` did: keys loaded, dropped on purpose, missing and unexpected."""

    loaded: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    unexpected: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        return (
            f"loaded {len(self.loaded)} tensors, dropped {len(self.dropped)} ({', '.join(self.dropped)}), "
            f"missing {len(self.missing)} {self.missing[:10]}, unexpected {len(self.unexpected)} "
            f"{self.unexpected[:10]}"
        )


def _find_resnet(target: nn.Module) -> ResNet:
    """The ResNet inside a SpaRC model (`.camera.backbone`), a CameraBackbone (`.backbone`) or itself."""
    for candidate in (
        target,
        getattr(target, "backbone", None),
        getattr(getattr(target, "camera", None), "backbone", None),
    ):
        if isinstance(candidate, ResNet):
            return candidate
    raise TypeError(
        f"{type(target).__name__} holds no ResNet: pass a SpaRC model, a CameraBackbone "
        "or a sparc.modules.resnet.ResNet"
    )


def _read_state_dict(source: dict[str, torch.Tensor] | str | os.PathLike) -> dict[str, torch.Tensor]:
    """A state_dict as given, or read safely (weights_only / safetensors) from a file."""
    if isinstance(source, dict):
        return source
    path = Path(source)
    if not path.is_file():
        raise CheckpointError(f"{path}: pretrained weights file not found; check the path")
    try:
        if path.suffix.lower() == ".safetensors":
            from safetensors.torch import load_file

            obj = load_file(str(path), device="cpu")
        else:
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(
            f"{path}: cannot read pretrained weights safely ({type(e).__name__}: "
            f"{str(e)[:200]}); a file with pickled code objects is refused"
        ) from None
    obj = obj.get("state_dict", obj) if isinstance(obj, dict) else obj
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: holds a {type(obj).__name__}, not a state_dict")
    return obj


def load_torchvision_resnet(
    target: nn.Module, state_dict_or_path: dict[str, torch.Tensor] | str | os.PathLike, strict: bool = True
) -> PretrainedReport:
    """Load torchvision-format ResNet ImageNet weights into the camera backbone of `target`.

    Drops `fc.*`; every other key must match the backbone by name and shape (`strict=False`: missing and
    unexpected keys are reported instead of raised; shape mismatches always raise, e.g. ResNet-50
    weights for a ResNet-18 variant). Returns a PretrainedReport.
    """
    resnet = _find_resnet(target)
    report = PretrainedReport()
    filtered = {}
    for key, value in _read_state_dict(state_dict_or_path).items():
        for prefix in _WRAPPER_PREFIXES:
            key = key[len(prefix) :] if key.startswith(prefix) else key
        if key.startswith(_DROPPED_PREFIXES):
            report.dropped.append(key)
        else:
            filtered[key] = value
    source = f"pretrained ResNet weights (for a ResNet-{resnet.depth} backbone)"
    report.missing, report.unexpected = load_state_dict_checked(
        resnet, filtered, strict=strict, source=source
    )
    report.loaded = [k for k in filtered if k not in report.unexpected]
    return report
