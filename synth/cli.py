"""`sparc-make-recording OUT_DIR [--format nuscenes|truckscenes] [--scenes N] [--frames N] [--seed N]
[--faults] [--version V] [--style flat|textured] [--layout slots|random] [--val-scenes N] [--val-seed N]
[--train] [--randomise full|slots|off] [--rand-KNOB VALUE ...]`.

A training recording (textured images, random layouts, train and val splits from disjoint seeds):
    sparc-make-recording OUT --train --scenes 40 --val-scenes 6 --frames 20 --seed 1
(--train is --style textured --layout random). A TruckScenes-format recording (4 cameras, 6 4D radars,
the 14 TruckScenes tables, objects out to 150 m; read with `sparc-run --format truckscenes`):
    sparc-make-recording OUT --format truckscenes --scenes 1 --frames 4
Domain randomisation (sparc.synth.randomise.Randomisation): --randomise picks a preset (default: full for
the random layout, slots for the slots layout) and each --rand-KNOB overrides one field of it, e.g.
    sparc-make-recording OUT --train --scenes 10 --frames 20 --rand-ground-grade 0.03 --rand-clutter 0
"""

from __future__ import annotations

import argparse
import dataclasses

from sparc.synth.faults import FAULT_KINDS, FAULT_SCENE
from sparc.synth.randomise import FULL, LAYOUT_DEFAULTS, PRESETS, Randomisation
from sparc.synth.recording import (
    SPLIT_ALL,
    SPLIT_FAULTS,
    SPLIT_MAIN,
    SPLIT_TRAIN,
    VAL_SEED_OFFSET,
    make_recording,
)
from sparc.synth.rig import FORMATS
from sparc.synth.tables import STYLES
from sparc.synth.world import LAYOUTS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="sparc-make-recording",
        description="Write a small synthetic recording in nuScenes format (13 tables, splits.json, camera "
        "JPEGs, radar .pcd sweeps, LIDAR_TOP keyframe files) that the official nuscenes-devkit "
        "loads, or in TruckScenes format (--format truckscenes: 14 tables, 4 cameras, 6 4D radars, "
        f"LIDAR_LEFT). Splits: {SPLIT_MAIN}, {SPLIT_ALL} and, with --faults, {SPLIT_FAULTS}.",
    )
    parser.add_argument("out_dir", metavar="OUT_DIR", help="the DATAROOT to write (created if missing)")
    parser.add_argument(
        "--format",
        choices=list(FORMATS),
        default="nuscenes",
        help="recording format (default: nuscenes); truckscenes: flat style and slots layout only, no "
        "--faults; read it back with sparc-run --format truckscenes",
    )
    parser.add_argument("--scenes", type=int, default=2, help="normal scenes (default: 2)")
    parser.add_argument("--frames", type=int, default=10, help="keyframes per scene at 2 Hz (default: 10)")
    parser.add_argument("--seed", type=int, default=0, help="random seed; same seed, same files (default: 0)")
    parser.add_argument(
        "--faults",
        action="store_true",
        help=f"add {FAULT_SCENE!r} with broken inputs ({', '.join(FAULT_KINDS)}), "
        "listed in OUT_DIR/faults.json",
    )
    parser.add_argument("--version", default="v1.0-mini", help="table folder name (default: v1.0-mini)")
    parser.add_argument(
        "--style",
        choices=STYLES,
        default=None,
        help="camera images: flat colours (default) or textured (ground and sky textures, shaded "
        "objects, exposure, blur, sensor noise; for training)",
    )
    parser.add_argument(
        "--layout",
        choices=LAYOUTS,
        default=None,
        help="actors: the fixed slots (default) or random (all 10 classes with size priors, 5-60 m, "
        "speeds both ways, occlusion, scenery)",
    )
    parser.add_argument(
        "--val-scenes",
        type=int,
        default=0,
        help=f"add N held-out scenes from --val-seed: then {SPLIT_TRAIN} = the --scenes scenes and "
        f"{SPLIT_MAIN} = the held-out ones (default: 0, {SPLIT_MAIN} = all scenes)",
    )
    parser.add_argument(
        "--val-seed",
        type=int,
        default=None,
        help=f"seed of the held-out scenes (default: seed + {VAL_SEED_OFFSET})",
    )
    parser.add_argument(
        "--train", action="store_true", help="training data: --style textured --layout random"
    )
    parser.add_argument(
        "--camera-sweeps",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="camera images at 12 Hz between the keyframes, as nuScenes records them (default); "
        "--no-camera-sweeps: keyframe images only, for training data (about 4x faster textured)",
    )
    _add_randomisation(parser)
    args = parser.parse_args(argv)
    style = args.style or ("textured" if args.train else "flat")
    layout = args.layout or ("random" if args.train else "slots")
    rand = _randomisation(args, layout)
    try:
        info = make_recording(
            args.out_dir,
            args.scenes,
            args.frames,
            args.seed,
            args.faults,
            args.version,
            style=style,
            layout=layout,
            val_scenes=args.val_scenes,
            val_seed=args.val_seed,
            format=args.format,
            randomisation=rand,
            camera_sweeps=args.camera_sweeps,
        )
    except ValueError as err:
        parser.error(str(err))
    print(
        f"wrote {len(info['scenes'])} scenes, {info['num_samples']} samples, {info['num_sample_data']} "
        f"sample_data, {info['num_annotations']} annotations, {len(info['faults'])} faults to "
        f"{info['dataroot']} ({info['bytes'] / 1e6:.1f} MB in {info['seconds']:.1f} s; {args.format}, "
        f"style {style}, layout {layout}, splits {', '.join(f'{k}: {len(v)}' for k, v in info['splits'].items())})"
    )
    return 0


def _flag(name: str) -> str:
    return "--rand-" + name.replace("_", "-")


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"{text!r}: use true or false")


def _add_randomisation(parser: argparse.ArgumentParser) -> None:
    """--randomise PRESET and one --rand-KNOB flag per Randomisation field (its type, no default)."""
    group = parser.add_argument_group("domain randomisation (sparc.synth.randomise.Randomisation)")
    group.add_argument(
        "--randomise",
        choices=list(PRESETS),
        default=None,
        help=f"preset the --rand-* flags start from (default per layout: {LAYOUT_DEFAULTS})",
    )
    for f in dataclasses.fields(Randomisation):
        default = getattr(FULL, f.name)
        kind = _bool if isinstance(default, bool) else type(default)
        group.add_argument(_flag(f.name), type=kind, default=None, metavar=kind.__name__.upper().lstrip("_"),
                           help=f"Randomisation.{f.name} (full preset: {default})")  # fmt: skip


def _randomisation(args: argparse.Namespace, layout: str) -> Randomisation:
    base = PRESETS[args.randomise or LAYOUT_DEFAULTS[layout]]
    changes = {f.name: getattr(args, "rand_" + f.name) for f in dataclasses.fields(Randomisation)}
    return base.replace(**{k: v for k, v in changes.items() if v is not None})


if __name__ == "__main__":
    raise SystemExit(main())
