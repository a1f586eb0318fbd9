"""`sparc-make-recording OUT_DIR [--scenes N] [--frames N] [--seed N] [--faults] [--version V]`."""

from __future__ import annotations

import argparse

from sparc.synth.faults import FAULT_KINDS, FAULT_SCENE
from sparc.synth.recording import SPLIT_ALL, SPLIT_FAULTS, SPLIT_MAIN, make_recording


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="sparc-make-recording",
        description="Write a small synthetic recording in nuScenes format (13 tables, splits.json, camera "
        "JPEGs, radar .pcd sweeps, LIDAR_TOP keyframe files) that the official nuscenes-devkit "
        f"loads. Splits: {SPLIT_MAIN}, {SPLIT_ALL} and, with --faults, {SPLIT_FAULTS}.",
    )
    parser.add_argument("out_dir", metavar="OUT_DIR", help="the DATAROOT to write (created if missing)")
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
    args = parser.parse_args(argv)
    try:
        info = make_recording(args.out_dir, args.scenes, args.frames, args.seed, args.faults, args.version)
    except ValueError as err:
        parser.error(str(err))
    print(
        f"wrote {len(info['scenes'])} scenes, {info['num_samples']} samples, {info['num_sample_data']} "
        f"sample_data, {info['num_annotations']} annotations, {len(info['faults'])} faults to "
        f"{info['dataroot']} ({info['bytes'] / 1e6:.1f} MB in {info['seconds']:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
