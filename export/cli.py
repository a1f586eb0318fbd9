"""`sparc-export CHECKPOINT -o EXPORT_DIR`: three ONNX graphs per precision, validated, plus a manifest.

Exit codes: 0 every requested precision exported and validated; 1 FP32 failed validation (nothing
published); 2 bad checkpoint or arguments; 3 an export step failed; 4 a requested reduced precision
(fp16, int8) failed validation: the precisions that passed are published and usable, the manifest's
`failed_precisions` (and the console's "NOT published" line) says which failed and why.
"""

from __future__ import annotations

import argparse
import sys

from sparc.export.errors import ExportError
from sparc.export.frames import FramesError
from sparc.export.graphs import DEFAULT_OPSET, OPS_MODES
from sparc.export.pipeline import ExportOptions, run
from sparc.runtime.procstats import large_blocks_from_system
from sparc.spec import DEFAULT_PRECISIONS, PRECISIONS


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sparc-export",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("checkpoint", help="sparc checkpoint (.pt or .safetensors), e.g. from sparc-init")
    p.add_argument("-o", "--output", required=True, help="export directory to create")
    p.add_argument("--precision", nargs="+", choices=PRECISIONS, default=list(DEFAULT_PRECISIONS))
    p.add_argument(
        "--ops",
        choices=OPS_MODES,
        default="custom",
        help="custom: sparc-domain nodes with standard fallbacks; standard: standard ONNX only",
    )
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET, help="standard ONNX opset")
    p.add_argument(
        "--max-radar-points",
        type=int,
        default=None,
        help="radar slot count P of the graphs (default: the checkpoint config's)",
    )
    p.add_argument(
        "--radar-buckets",
        type=int,
        nargs="*",
        default=None,
        metavar="SLOTS",
        help="radar shape buckets: the radar encoder and decoder also at these radar slot counts below P; "
        "sparc-run runs the smallest that holds a frame's points (default: 256 512 768 1024 1536 2048 below P; "
        "the flag alone: none)",
    )
    p.add_argument("--variant", default=None, help="refuse a checkpoint of another variant (e.g. tiny)")
    p.add_argument(
        "--validate-data",
        default=None,
        help="nuScenes-format DATAROOT for validation (default: a generated recording)",
    )
    p.add_argument("--validate-version", default=None, help="table folder under DATAROOT (auto-detected)")
    p.add_argument("--validate-frames", type=int, default=3, help="consecutive frames (>= 3)")
    p.add_argument(
        "--accuracy-split",
        default=None,
        help="labelled --validate-data: the split whose NDS/mAP gates each precision against torch fp32 "
        "(default: the recording's val split, else every scene)",
    )
    p.add_argument(
        "--accuracy-frames",
        type=int,
        default=100,
        help="frames of the accuracy split the gate runs on (the first ones in time order); a reduced "
        "precision judged on fewer than 100 (a shorter split) gets a verdict marked limited (default: 100)",
    )
    p.add_argument(
        "--calibration-frames",
        type=int,
        default=64,
        help="int8: recorded frames the activation ranges are calibrated on, spread over the scenes of "
        "--calibration-data (default: 64)",
    )
    p.add_argument(
        "--calibration-data",
        default=None,
        help="int8: nuScenes-format DATAROOT to calibrate on (default: a generated recording, so that "
        "--validate-data's frames stay held out for the accuracy gate)",
    )
    p.add_argument("--no-accuracy", action="store_true", help="skip the NDS/mAP accuracy gate")
    p.add_argument(
        "--backends",
        nargs="+",
        choices=("ort", "openvino"),
        default=["ort"],
        help="validate on these backends too; openvino: each fp32 graph in f32 and bf16, recorded in "
        "the manifest for sparc-run --backend openvino --precision best (needs the openvino extra)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing export directory")
    p.add_argument(
        "--keep-failed",
        action="store_true",
        help="on a validation failure keep the graphs in EXPORT_DIR.failed for inspection",
    )
    p.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="print every validation row and FP16 measurement (always in EXPORT_DIR/validation.txt)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.validate_frames < 3:
        print(
            "sparc-export: --validate-frames must be >= 3 (the memory path needs consecutive frames)",
            file=sys.stderr,
        )
        return 2
    opts = ExportOptions(
        checkpoint=args.checkpoint,
        out_dir=args.output,
        precisions=tuple(p for p in PRECISIONS if p in args.precision),
        ops_mode=args.ops,
        backends=tuple(args.backends),
        opset=args.opset,
        max_radar_points=args.max_radar_points,
        radar_buckets=None if args.radar_buckets is None else tuple(args.radar_buckets),
        validate_data=args.validate_data,
        validate_version=args.validate_version,
        frames=args.validate_frames,
        accuracy_split=args.accuracy_split,
        accuracy_frames=args.accuracy_frames,
        calibration_frames=args.calibration_frames,
        calibration_data=args.calibration_data,
        accuracy=not args.no_accuracy,
        variant=args.variant,
        force=args.force,
        keep_failed=args.keep_failed,
        verbose=args.verbose,
    )
    from sparc.checkpoint import CheckpointError
    from sparc.config import ConfigError

    try:
        return run(opts)
    except (CheckpointError, ConfigError) as e:
        print(f"sparc-export: {e}", file=sys.stderr)
        return 2
    except (ExportError, FramesError) as e:
        print(f"sparc-export: {e}", file=sys.stderr)
        return 3


def entry() -> int:
    """The `sparc-export` command: `main` in a process of its own, whose large allocations (the
    validation sessions' activations) go back to the system when freed; in-process callers of `main`
    keep their allocator's settings."""
    large_blocks_from_system()
    return main()


if __name__ == "__main__":
    sys.exit(entry())
