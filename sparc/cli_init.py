"""`sparc-init`: write a seeded random-init SpaRC checkpoint for any preset.

    sparc-init --variant tiny --seed 0 -o tiny.pt
    sparc-init --variant base --seed 1 -o base.safetensors --set num_queries=900 --set radar.grid_size=0.1

Same variant, overrides and seed -> bit-identical weights. Such checkpoints exercise export, validation,
runtime and benchmarks before a trained checkpoint exists; their detections mean nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from sparc.config import PRESETS, ConfigError, SpaRCConfig, get_config, reduced_config

CALIBRATION_IMAGES = 2  # synthetic images for the BatchNorm statistics of a random-init backbone
CALIBRATION_SIZE = (128, 384)  # (H, W); per-channel statistics barely depend on the image size


def parse_value(text: str, current: Any, field: str) -> Any:
    """Parse `text` for a config field whose current value is `current` (its type decides)."""
    if isinstance(current, dict):
        raise ConfigError(f"--set {field}=...: set its fields one by one, e.g. --set {field}.num_stages=3")
    if isinstance(current, list):
        items = json.loads(text) if text.strip().startswith("[") else text.split(",")
        proto = current[0] if current else text
        return [parse_value(str(v) if not isinstance(v, str) else v, proto, field) for v in items]
    if isinstance(current, str):
        return text
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        raise ConfigError(f"--set {field}={text}: not a valid {type(current).__name__}") from None
    if isinstance(current, bool) and isinstance(value, bool):
        return value
    if (
        isinstance(current, int)
        and not isinstance(current, bool)
        and isinstance(value, int)
        and not isinstance(value, bool)
    ):
        return value
    if isinstance(current, float) and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    raise ConfigError(f"--set {field}={text}: expected a {type(current).__name__} like {current!r}")


def apply_overrides(cfg: SpaRCConfig, assignments: Sequence[str]) -> SpaRCConfig:
    """cfg with each "field=value" / "radar.field=value" applied; ConfigError names a bad one."""
    d = cfg.to_dict()
    for assignment in assignments:
        key, sep, text = assignment.partition("=")
        if not sep:
            raise ConfigError(f"--set {assignment!r}: use FIELD=VALUE, e.g. --set num_queries=900")
        *parents, leaf = key.strip().split(".")
        node = d
        for p in parents:
            if not isinstance(node.get(p), dict):
                raise ConfigError(f"--set {key}: {p!r} is not a config section (only 'radar' is)")
            node = node[p]
        if leaf not in node:
            raise ConfigError(f"--set {key}: unknown field; known: {sorted(node)}")
        node[leaf] = parse_value(text.strip(), node[leaf], key)
    return SpaRCConfig.from_dict(d)


def calibration_images(seed: int, n: int = CALIBRATION_IMAGES, size: tuple[int, int] = CALIBRATION_SIZE):
    """Seeded smooth synthetic uint8 BGR images (n, H, W, 3): upsampled coarse colour noise + fine noise."""
    import torch
    import torch.nn.functional as F

    g = torch.Generator().manual_seed(seed)
    h, w = size
    coarse = (
        torch.rand(n, 3, h // 16, w // 16, generator=g, dtype=torch.float64) * 255.0
    )  # (n, 3, h/16, w/16)
    smooth = F.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=False)  # (n, 3, H, W)
    fine = torch.randn(n, 3, h, w, generator=g, dtype=torch.float64) * 20.0  # (n, 3, H, W)
    img = (smooth + fine).round().clamp(0, 255).to(torch.uint8)  # (n, 3, H, W)
    return img.permute(0, 2, 3, 1).contiguous()  # (n, H, W, 3)


def seeded_module(factory: Callable[[], Any], seed: int, calibrate_bn: bool = True):
    """factory() under torch.manual_seed(seed), without disturbing the caller's RNG state; with
    `calibrate_bn`, every CameraBackbone inside gets BatchNorm statistics from seeded synthetic images."""
    import torch

    from sparc.modules.camera_backbone import CameraBackbone

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        module = factory()
    if calibrate_bn:
        for sub in module.modules():
            if isinstance(sub, CameraBackbone):
                sub.calibrate_batchnorm(calibration_images(seed))
    return module.eval()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sparc-init",
        description="Write a seeded random-init SpaRC checkpoint (config + weights in one file). "
        "The same variant, overrides and seed always give bit-identical weights.",
        epilog="examples:\n  sparc-init --variant tiny --seed 0 -o tiny.pt\n"
        "  sparc-init --variant large -o large.safetensors --set image_size=256,704\n"
        "  sparc-init --variant base --reduced -o base_small.pt   # test-sized shapes",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--variant", required=True, choices=sorted(PRESETS), help="model preset")
    p.add_argument("--seed", type=int, default=0, help="torch RNG seed for the init (default 0)")
    p.add_argument(
        "-o",
        "--output",
        required=True,
        type=Path,
        help="checkpoint path; '.safetensors' writes safetensors, anything else torch.save",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="change a config field, e.g. num_queries=900, image_size=256,704, "
        "radar.grid_size=0.1 (repeatable)",
    )
    p.add_argument(
        "--reduced",
        action="store_true",
        help="start from the preset's reduced (test-sized) config, sparc.config.reduced_config",
    )
    p.add_argument(
        "--no-bn-calibration",
        dest="calibrate_bn",
        action="store_false",
        help="keep identity BatchNorm statistics (a random ResNet-101 then overflows FP16)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        base = reduced_config(args.variant) if args.reduced else get_config(args.variant)
        cfg = apply_overrides(base, args.overrides)
    except ConfigError as e:
        print(f"sparc-init: error: {e}", file=sys.stderr)
        return 2
    from sparc import __version__
    from sparc.checkpoint import checkpoint_sha256, save_checkpoint
    from sparc.model import build_model

    model = seeded_module(lambda: build_model(cfg), args.seed, args.calibrate_bn)
    import torch

    meta = {
        "init": "random",
        "seed": args.seed,
        "variant": args.variant,
        "reduced": args.reduced,
        "overrides": list(args.overrides),
        "bn_calibration": args.calibrate_bn,
        "sparc_version": __version__,
        "torch_version": torch.__version__,
    }
    path = save_checkpoint(args.output, cfg, model.state_dict(), meta)
    n_params = sum(p.numel() for p in model.parameters())
    print(
        f"wrote {path}: variant {cfg.name}, seed {args.seed}, {n_params / 1e6:.2f} M parameters, "
        f"sha256 {checkpoint_sha256(path)}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
