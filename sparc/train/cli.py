"""`sparc-train`: a shell over sparc.train.trainer.train (parse, build a TrainConfig, report)."""

from __future__ import annotations

import argparse
import json
import sys

from sparc.errors import SparcError
from sparc.train.config import DEVICES, PRECISIONS, TrainConfig


def build_parser() -> argparse.ArgumentParser:
    d = TrainConfig()
    p = argparse.ArgumentParser(
        prog="sparc-train",
        description="Train a SpaRC checkpoint on a labelled "
        "nuScenes-format recording (streaming, one keyframe per step).",
    )
    p.add_argument("--variant", default=d.variant, help="model preset (default %(default)s)")
    p.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="DATAROOT",
        help="the labelled recording, or several: their --split scenes train together (one pool, "
        "shuffled by scene); --val-split is read from the first",
    )
    p.add_argument("--version", default=d.version, help="table folder under DATAROOT (default %(default)s)")
    p.add_argument(
        "--split", default=None, help="training split (splits.json or official); default: all scenes"
    )
    p.add_argument("--val-split", default=None, help="split evaluated at the end (nuScenes DetectionEval)")
    p.add_argument("--out", required=True, help="checkpoint written every --checkpoint-every steps")
    p.add_argument("--init", default=None, help="start from this checkpoint's weights (same variant)")
    p.add_argument("--steps", type=int, default=d.steps)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--warmup-steps", type=int, default=d.warmup_steps)
    p.add_argument(
        "--backbone-lr-mult",
        type=float,
        default=d.backbone_lr_mult,
        help="camera backbone lr = --lr x this (default %(default)s, StreamPETR's for ImageNet weights; "
        "1.0 suits a backbone trained from scratch). --resume applies a new value, --lr and --steps",
    )
    p.add_argument(
        "--dn-groups",
        type=int,
        default=d.dn_groups,
        help="query denoising: noisy ground-truth copies per frame as extra training queries "
        "(default %(default)s; 0 = off; sparc/train/denoising.py)",
    )
    p.add_argument(
        "--dn-noise-scale",
        type=float,
        default=d.dn_noise_scale,
        help="denoising centre noise as a fraction of the half extent (default %(default)s, StreamPETR's)",
    )
    p.add_argument(
        "--streams",
        type=int,
        default=d.streams,
        help="scene streams per optimizer step, each with its own memory; gradients accumulated "
        "(default %(default)s)",
    )
    p.add_argument(
        "--rar-alpha-lr-mult",
        type=_optional_float,
        default=d.rar_alpha_lr_mult,
        metavar="M|none",
        help="RAR's alpha trains at --lr x M without weight decay (default %(default)s); none: in the "
        "main group (the old recipe)",
    )
    p.add_argument(
        "--rar-offsets-lr-mult",
        type=float,
        default=d.rar_offsets_lr_mult,
        metavar="M",
        help="with --rar-offsets, their projections train at --lr x M (default %(default)s)",
    )
    p.add_argument("--no-augment", action="store_true", help="no image or BEV augmentation")
    for name, help_ in (
        ("drop-radar", "per frame: every radar sweep removed"),
        ("drop-radar-sensor", "per radar and frame: that radar's sweeps removed"),
        ("drop-camera", "per camera and frame: the image zero-filled"),
    ):
        field = f"{name.replace('-', '_')}_prob"
        p.add_argument(
            f"--{name}",
            type=float,
            default=getattr(d, field),
            dest=field,
            help=f"{help_} (default %(default)s)",
        )
    p.add_argument(
        "--bn-reestimate-frames",
        type=int,
        default=d.bn_reestimate_frames,
        help="with --train-bn: BatchNorm statistics re-estimated over this many mixed training frames "
        "before --publish (default %(default)s; 0 = keep the running statistics)",
    )
    p.add_argument(
        "--cls-weight",
        type=float,
        default=d.cls_weight,
        help="focal classification weight, of the loss and of the Hungarian cost (default %(default)s)",
    )
    p.add_argument(
        "--box-weight",
        type=float,
        default=d.box_weight,
        help="L1 box-code weight, of the loss and of the Hungarian cost (default %(default)s)",
    )
    p.add_argument(
        "--code-weights",
        type=_code_weights,
        default=d.code_weights,
        metavar="W,...",
        help="10 comma-separated L1 weights of the box code (x, y, z, log w, log l, log h, sin, cos, vx, vy); "
        "default DETR3D's 1 x 8 + 0.2 x 2, StreamPETR's 2,2,1,1,1,1,1,1,1,1. --resume applies new weights",
    )
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--device", choices=DEVICES, default=d.device)
    p.add_argument(
        "--precision",
        choices=PRECISIONS,
        default=d.precision,
        help="bf16: autocast of the forward (CUDA, or a CPU with AVX512-BF16 or AMX; elsewhere torch "
        "emulates bf16, about 14x slower than fp32: sparc-train warns)",
    )
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from OUT.trainstate.pt exactly (a finished run: evaluate and publish only)",
    )
    p.add_argument(
        "--publish",
        default=None,
        metavar="DST",
        help="at the end, write DST (.safetensors, FP16 weights) with the run's record and val metrics",
    )
    p.add_argument("--log", default=None, help="JSONL step log (default OUT.log.jsonl; PNG beside it)")
    p.add_argument("--reduced", action="store_true", help="the variant's reduced test config")
    p.add_argument(
        "--rar-offsets",
        action="store_true",
        help="RAR also returns where its radar points lie relative to each query (not in the paper; "
        "sparc/modules/rar.py); --init may name a checkpoint trained without it",
    )
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    p.add_argument(
        "--train-bn",
        action="store_true",
        help="backbone BatchNorm in train mode (from scratch, without ImageNet weights); default: frozen",
    )
    p.add_argument(
        "--qat",
        action="store_true",
        help="quantisation-aware fine-tune of --init: fake INT8 where the export quantises (camera "
        "Convs); the checkpoint carries the activation scales the INT8 export then uses",
    )
    p.add_argument(
        "--qat-freeze-observers-after",
        type=int,
        default=d.qat_freeze_observers_after,
        help="with --qat: steps after which the activation scales stop moving (default %(default)s)",
    )
    return p


def _optional_float(text: str) -> float | None:
    """A float, or None for `none`."""
    if text.strip().lower() == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give a number or none") from None


def _code_weights(text: str) -> tuple[float, ...]:
    """`--code-weights 2,2,1,...`: ten floats (the count is checked by TrainConfig, with its message)."""
    try:
        return tuple(float(w) for w in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give 10 comma-separated numbers") from None


def train_config(a: argparse.Namespace) -> TrainConfig:
    """The TrainConfig of parsed arguments (raises TrainError on a bad value)."""
    return TrainConfig(
        variant=a.variant,
        data=tuple(a.data),
        version=a.version,
        split=a.split,
        val_split=a.val_split,
        out=a.out,
        init=a.init,
        steps=a.steps,
        lr=a.lr,
        warmup_steps=a.warmup_steps,
        backbone_lr_mult=a.backbone_lr_mult,
        dn_groups=a.dn_groups,
        dn_noise_scale=a.dn_noise_scale,
        streams=a.streams,
        rar_alpha_lr_mult=a.rar_alpha_lr_mult,
        rar_offsets_lr_mult=a.rar_offsets_lr_mult,
        augment=not a.no_augment,
        drop_radar_prob=a.drop_radar_prob,
        drop_radar_sensor_prob=a.drop_radar_sensor_prob,
        drop_camera_prob=a.drop_camera_prob,
        bn_reestimate_frames=a.bn_reestimate_frames,
        cls_weight=a.cls_weight,
        box_weight=a.box_weight,
        match_cls_weight=a.cls_weight,
        match_box_weight=a.box_weight,
        code_weights=a.code_weights,
        seed=a.seed,
        device=a.device,
        precision=a.precision,
        checkpoint_every=a.checkpoint_every,
        log=a.log,
        reduced=a.reduced,
        model_overrides={"rar_offsets": True} if a.rar_offsets else {},
        threads=a.threads,
        progress=not a.no_progress,
        freeze_bn=not a.train_bn,
        qat=a.qat,
        qat_freeze_observers_after=a.qat_freeze_observers_after,
    )


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    from sparc.train.trainer import train

    try:
        tc = train_config(a)
        result = train(tc, resume=a.resume, evaluate=not a.publish)
        if a.publish:
            result.evaluation = _publish(tc, a.publish, result, argv)
    except SparcError as err:
        print(f"sparc-train: error: {err}", file=sys.stderr)
        return 2
    done = result.records[-1] if result.records else None
    rate = (result.steps - (result.records[0].step - 1 if result.records else 0)) / max(result.wall_s, 1e-9)
    print(
        f"trained {result.steps} steps in {result.wall_s:.1f} s ({rate:.2f} step/s); "
        f"last loss {result.final_loss:.4f}; checkpoint {result.checkpoint}; log {result.log}"
        + (f"; plot {result.plot}" if result.plot else "")
    )
    if done is not None:
        print(f"mean step time {sum(r.step_s for r in result.records) / len(result.records):.3f} s")
    if a.publish:
        print(f"published {a.publish}")
    if result.evaluation is not None:
        print(
            "evaluation: "
            + json.dumps(
                {
                    k: v
                    for k, v in result.evaluation.items()
                    if k in ("split", "frames", "NDS", "mAP", "scorer", "note")
                }
            )
        )
    return 0


def _publish(tc: TrainConfig, dst: str, result, argv: list[str] | None) -> dict | None:
    """Write DST, then score the published (FP16-stored) weights so the recorded metrics are theirs."""
    from sparc.checkpoint import load_model
    from sparc.train.evaluate import evaluate
    from sparc.train.publish import publish
    from sparc.train.steplog import read_log

    command = "sparc-train " + " ".join(sys.argv[1:] if argv is None else argv)
    records = read_log(tc.log_path)
    src = tc.out
    if not tc.freeze_bn and tc.bn_reestimate_frames > 0:  # BatchNorm trained: its running stats are
        from sparc.train.batchnorm import reestimate_checkpoint  # those of the last scenes trained

        src = str(reestimate_checkpoint(tc.out, f"{tc.out}.bn.pt", tc))
    publish(src, dst, log_records=records, command=command)
    if not tc.val_split:
        return None
    model = load_model(dst)
    evaluation = evaluate(
        model, tc.val_data, tc.version, tc.val_split, out_dir=f"{dst}.eval", device=tc.device
    )
    publish(src, dst, log_records=records, evaluation=evaluation, command=command)
    return evaluation


if __name__ == "__main__":
    sys.exit(main())
