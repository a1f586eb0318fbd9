"""Streaming temporal training (StreamPETR): one keyframe per step and scene stream, scenes in a seeded
order, frames of a scene in time order, each stream's decoder memory carried between steps (detached)
and reset at scene starts through the runtime's MemoryState (prev_exists = 0).

Per step and stream (TrainConfig.streams, gradients accumulated over them): the stream's frame with
sensor dropout and augmentation (sparc.train.recipe), camera backbone, radar encoder and
`FusionDecoder.forward_train` (bf16 autocast when asked), Hungarian matching and losses on every decoder
layer (sparc.train.losses), backward of loss / streams. Then gradient clipping and one AdamW step with
linear warm-up and cosine decay; RAR's alpha has its own group (TrainConfig.rar_alpha_lr_mult).
Every `checkpoint_every` steps and at the end: the train state (weights, optimizer, scheduler, RNG, each
stream's memory; OUT.trainstate.pt) and the checkpoint (OUT, sparc.checkpoint), each
written atomically, the state first. `resume=True` continues from the state file and gives the same
weights as an uninterrupted run. A NaN/inf loss term or gradient stops the run before the optimizer
step with a TrainError naming the step and the term; the files on disk stay those of the last good
checkpoint.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from sparc.atomic import atomic_path
from sparc.checkpoint import save_checkpoint
from sparc.config import ConfigError, SpaRCConfig
from sparc.model import SpaRC
from sparc.modules.rar import RangeAdaptiveRadarAttention
from sparc.runtime.preprocess.memory import MemoryState
from sparc.train.augment import bev_ego_delta
from sparc.train.config import TrainConfig
from sparc.train.data import TrainFrames
from sparc.train.denoising import make_denoising
from sparc.train.errors import TrainError
from sparc.train.init import load_init, read_init
from sparc.train.losses import denoising_losses, detection_losses
from sparc.train.qat import META_KEY as QAT_META_KEY
from sparc.train.qat import attach as attach_qat
from sparc.train.recipe import StreamFrame, stream_frame
from sparc.train.steplog import StepRecord, plot_losses, read_log, write_log

log = logging.getLogger(__name__)

STATE_FORMAT = "sparc-train-state"
STATE_VERSION = 1


def lr_factor(step: int, tc: TrainConfig) -> float:
    """Learning-rate multiplier at 0-based `step`: linear warm-up, then cosine decay to min_lr_ratio."""
    if step < tc.warmup_steps:
        return tc.warmup_ratio + (1.0 - tc.warmup_ratio) * step / tc.warmup_steps
    span = max(1, tc.steps - tc.warmup_steps)
    progress = min(1.0, (step - tc.warmup_steps) / span)
    return tc.min_lr_ratio + (1.0 - tc.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def autocast(tc: TrainConfig):
    """bf16 autocast of the forward for precision="bf16" (CPU with AMX, or CUDA); a no-op for fp32."""
    if tc.precision == "bf16":
        return torch.autocast(tc.device, dtype=torch.bfloat16)
    return torch.autocast(tc.device, enabled=False)


def cpu_has_native_bf16() -> bool:
    """Whether this CPU computes bf16 matmuls natively (AVX512-BF16 or AMX). Without either, torch's CPU
    kernels emulate bf16: a tiny step measured 63 s in bf16 vs 4.5 s in fp32 on an AVX2-only EPYC."""
    probes = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(getattr(torch.cpu, p, lambda: False)() for p in probes)


def warn_if_emulated_bf16(tc: TrainConfig) -> bool:
    """Log a warning (and return True) when bf16 autocast on the CPU would be emulated."""
    if tc.precision != "bf16" or tc.device != "cpu" or cpu_has_native_bf16():
        return False
    log.warning(
        "--precision bf16 on a CPU without AVX512-BF16 or AMX: torch emulates bf16 there, about 14x "
        "slower than fp32 (measured); use --precision fp32 on this machine"
    )
    return True


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    try:  # kernels without a deterministic variant warn (CPU kernels are deterministic for a thread count)
        torch.use_deterministic_algorithms(True, warn_only=True)
        # ...but not its NaN-filling of every torch.empty: measured as the largest CPU cost of a step
        torch.utils.deterministic.fill_uninitialized_memory = False
    except RuntimeError:  # pragma: no cover - older torch
        pass


@dataclass
class TrainResult:
    checkpoint: str
    steps: int
    wall_s: float
    final_loss: float
    log: str
    plot: str | None = None
    evaluation: dict | None = None
    records: list[StepRecord] = field(default_factory=list)


class Trainer:
    """Everything of one run; checks its inputs in the constructor, before any step."""

    def __init__(self, tc: TrainConfig):
        self.tc = tc
        if tc.device == "cuda" and not torch.cuda.is_available():
            raise TrainError("device='cuda' but torch sees no CUDA device; use --device cpu")
        if tc.threads:
            torch.set_num_threads(int(tc.threads))
        warn_if_emulated_bf16(tc)
        seed_everything(tc.seed)
        self.cfg = tc.model_config()
        init = read_init(tc.init, self.cfg) if tc.init else None
        if not all(tc.roots):
            raise TrainError("no recording given: pass the DATAROOT of a labelled nuScenes-format recording")
        self.data = TrainFrames(
            tc.roots,
            tc.version,
            tc.split,
            self.cfg,
            seed=tc.seed,
            cache_frames=tc.cache_frames,
            min_box_points=tc.min_box_points,
        )
        self.device = torch.device(tc.device)
        self.model = SpaRC(self.cfg)
        if init is not None:
            load_init(self.model, init)
        self.model.to(self.device)
        # fake quantisation where the INT8 export quantises (sparc.train.qat), observers outside the model
        self.qat = attach_qat(self.model, tc.qat_settings()) if tc.qat else None
        self.optimizer = torch.optim.AdamW(self._param_groups(), lr=tc.lr, weight_decay=tc.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda s: lr_factor(s, tc))
        spec = self.model.specs["fusion_decoder"]
        self.memories = [MemoryState(spec) for _ in range(tc.streams)]  # one per scene stream
        self.memory = self.memories[0]
        self.state_names = [s for s, _ in self.memory.pairs]
        self.step = 0
        self.records: list[StepRecord] = []

    # ------------------------------------------------------------------ set-up

    def _alpha_params(self) -> list[nn.Parameter]:
        """RAR's distance penalties (one per decoder layer) when they train in their own group."""
        if self.tc.rar_alpha_lr_mult is None:
            return []
        return [m.alpha for m in self.model.modules() if isinstance(m, RangeAdaptiveRadarAttention)]

    def _param_groups(self) -> list[dict]:
        """rest, backbone (lr x backbone_lr_mult), with rar_alpha_lr_mult RAR's alphas at lr x that
        without weight decay (at the shared lr AdamW moves a scalar initialised at r_max / 2 by about lr
        per step, i.e. not at all over a run) and RAR's offset projections at lr x rar_offsets_lr_mult."""
        tc = self.tc
        backbone = [p for p in self.model.camera.backbone.parameters() if p.requires_grad]
        alphas = self._alpha_params()
        offsets = [p for n, p in self.model.named_parameters() if ".offset_proj." in n and p.requires_grad]
        ids = {id(p) for p in backbone + alphas + offsets}
        rest = [p for p in self.model.parameters() if p.requires_grad and id(p) not in ids]
        groups = [{"params": rest, "lr": tc.lr}, {"params": backbone, "lr": tc.lr * tc.backbone_lr_mult}]
        if alphas:
            groups.append({"params": alphas, "lr": tc.lr * tc.rar_alpha_lr_mult, "weight_decay": 0.0})
        if offsets:
            groups.append({"params": offsets, "lr": tc.lr * tc.rar_offsets_lr_mult})
        return groups

    def _train_mode(self) -> None:
        self.model.train()
        if self.tc.freeze_bn:
            for m in self.model.modules():
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.eval()

    # ------------------------------------------------------------------ one step

    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a)).to(self.device)

    def forward(self, arrays: dict[str, np.ndarray], feeds: dict[str, np.ndarray], dn=None):
        """Raw per-layer predictions (TrainOutputs) of one frame's graph inputs (a PreparedFrame's or a
        StreamFrame's arrays) under the memory feeds, with denoising queries dn
        (sparc.train.denoising.DenoisingQueries) when given."""
        a = {**arrays, **feeds}
        t = {k: self._tensor(v) for k, v in a.items()}
        m = self.model
        with autocast(self.tc):
            f16, f32 = m.camera(t["images"])
            radar_feats = m.radar(t["radar_points"], t["radar_valid"])
            return m.decoder.forward_train(
                f16,
                f32,
                radar_feats,
                t["radar_points"],
                t["radar_valid"],
                t["ego2img"],
                *(t[n] for n in self.state_names),
                t["ego_delta"],
                t["dt"],
                t["prev_exists"],
                *((dn.ref, dn.group) if dn is not None else ()),
            )

    def _stream_loss(self, stream: int, step1: int):
        """Forward and backward (loss / streams) of one stream's frame at this step; returns
        (StreamFrame, loss, terms, new memory outputs, StepInfo). Nothing is committed."""
        tc = self.tc
        sf: StreamFrame = stream_frame(self.data, tc, self.step, stream)
        feeds, info = self.memories[stream].feeds(sf.prepared.frame)
        if sf.bev is not None:  # the memory lives in the visit's augmented reference frames
            feeds["ego_delta"] = bev_ego_delta(feeds["ego_delta"], sf.bev)
        labels, targets = self._tensor(sf.labels), self._tensor(sf.codes)
        dn = make_denoising(
            labels, targets, self.model.decoder.head.coder, self.cfg.num_classes, tc, self.cfg.num_queries
        )
        out = self.forward(sf.arrays, feeds, dn)
        loss, terms, _ = detection_losses(
            out.logits.float(), out.codes.float(), out.valid, labels, targets, tc
        )
        if dn is not None:
            terms.update(denoising_losses(out.dn_logits.float(), out.dn_codes.float(), dn, tc))
            loss = sum(terms.values())
        for name, value in terms.items():
            if not torch.isfinite(value):
                raise TrainError(
                    f"step {step1}: loss term {name} is {value.item()} on {sf.prepared.frame.label}; "
                    f"stopped before the update, the last good checkpoint ({tc.out}) is kept"
                )
        (loss / tc.streams).backward()
        outs = dict(zip((o for _, o in self.memory.pairs), out.new_mem))
        new_mem = {k: v.detach().float().cpu().numpy() for k, v in outs.items()}
        return sf, loss.detach(), {k: v.detach() for k, v in terms.items()}, new_mem, info

    def train_step(self) -> StepRecord:
        tc, start = self.tc, time.perf_counter()
        step1 = self.step + 1
        self._train_mode()
        self.optimizer.zero_grad(set_to_none=True)
        done = [self._stream_loss(k, step1) for k in range(tc.streams)]
        loss = sum(d[1] for d in done) / tc.streams
        terms = {name: sum(d[2][name] for d in done) / tc.streams for name in done[0][2]}
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), tc.grad_clip)
        if not torch.isfinite(grad_norm):
            frames = ", ".join(d[0].prepared.frame.label for d in done)
            raise TrainError(
                f"step {step1}: the gradient norm is {grad_norm.item()} (loss {loss.item():.4f}) on "
                f"{frames}; stopped before the update, the last good checkpoint ({tc.out}) is kept"
            )
        lr = self.optimizer.param_groups[0]["lr"]
        self.optimizer.step()
        with torch.no_grad():
            for alpha in self._alpha_params():
                alpha.clamp_(min=tc.rar_alpha_min)
        self.scheduler.step()
        for memory, (sf, _, _, new_mem, _) in zip(self.memories, done):
            memory.commit(sf.prepared.frame, new_mem)
        self.step = step1
        if self.qat is not None:
            self.qat.on_step(self.step)
        return StepRecord(
            step=step1,
            loss=float(loss),
            terms={k: float(v) for k, v in terms.items()},
            lr=lr,
            grad_norm=float(grad_norm),
            step_s=time.perf_counter() - start,
            frame=" | ".join(d[0].prepared.frame.label for d in done),
            num_gt=sum(len(d[0].labels) for d in done),
            memory=" | ".join(d[4].to_dict()["memory"] for d in done),
            recording=" | ".join(self.data.root_of(d[0].index) for d in done),
        )

    # ------------------------------------------------------------------ checkpoints and resume

    def save(self) -> None:
        """Train state, then checkpoint, each atomic (a crash between them leaves a state that resumes)."""
        tc = self.tc
        state = {
            "format": STATE_FORMAT,
            "format_version": STATE_VERSION,
            "step": self.step,
            "model_config": json.dumps(self.cfg.to_dict(), sort_keys=True),
            "seed": tc.seed,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "memory": {k: torch.from_numpy(np.array(v)) for k, v in self.memory.arrays.items()},
            "memories": [
                {k: torch.from_numpy(np.array(v)) for k, v in m.arrays.items()} for m in self.memories
            ],
        }
        if self.qat is not None:
            state["qat"] = self.qat.quantisers.state_dict()
        if torch.cuda.is_available() and self.device.type == "cuda":
            state["cuda_rng"] = torch.cuda.get_rng_state()
        with atomic_path(tc.state_path) as tmp:
            torch.save(state, tmp)
        meta = {
            "origin": "sparc-train",
            "trained_steps": self.step,
            "seed": tc.seed,
            "train_config": tc.to_dict(),
            "last_loss": self.records[-1].loss if self.records else None,
        }
        if self.qat is not None:
            meta[QAT_META_KEY] = self.qat.meta()
        save_checkpoint(tc.out, self.cfg, self.model.state_dict(), meta)

    def resume(self) -> None:
        """Continue from OUT.trainstate.pt: weights, optimizer, scheduler, RNG and memory as saved."""
        path = self.tc.state_path
        if not os.path.exists(path):
            raise TrainError(
                f"--resume: no train state {path} (written with every checkpoint of --out "
                f"{self.tc.out}); start without --resume"
            )
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:
            raise TrainError(f"--resume: {path} cannot be read ({type(err).__name__}: {err})") from err
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise TrainError(f"--resume: {path} is not a sparc train state")
        if not self._same_model_config(state["model_config"]):
            raise TrainError(
                f"--resume: {path} was written for another model config (variant, --reduced or "
                "overrides differ); resume with the original options"
            )
        if state["seed"] != self.tc.seed:
            raise TrainError(f"--resume: {path} was trained with --seed {state['seed']}, not {self.tc.seed}")
        if state["step"] > self.tc.steps:
            raise TrainError(
                f"--resume: {path} is at step {state['step']}, past --steps {self.tc.steps}; "
                "raise --steps to train on"
            )
        self.model.load_state_dict(state["model"])
        saved_groups = len(state["optimizer"]["param_groups"])
        if saved_groups != len(self.optimizer.param_groups):
            raise TrainError(
                f"--resume: {path} has {saved_groups} optimizer groups, this run {len(self.optimizer.param_groups)}"
                " (RAR's alpha trains in its own group unless rar_alpha_lr_mult is None); resume with the "
                "original options"
            )
        memories = state.get("memories", [state["memory"]])
        if len(memories) != self.tc.streams:
            raise TrainError(
                f"--resume: {path} was trained with {len(memories)} stream(s), not --streams {self.tc.streams}"
            )
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self._apply_schedule()
        torch.set_rng_state(state["torch_rng"])
        if "cuda_rng" in state and self.device.type == "cuda":
            torch.cuda.set_rng_state(state["cuda_rng"])
        self.step = int(state["step"])
        if self.qat is not None:
            self._resume_qat(state, path)
        for k, memory in enumerate(self.memories if self.step > 0 else []):
            # each stream's memory after its last trained frame, with that frame's pose and time
            prev = self.data.frames[self.data.locate(self.step - 1, k, self.tc.streams)[0]]
            memory.commit(prev, {o: memories[k][i].numpy() for i, o in memory.pairs})
        self.records = [r for r in read_log(self.tc.log_path) if r.step <= self.step]
        write_log(self.tc.log_path, self.records)

    def _resume_qat(self, state: dict, path: str) -> None:
        """The fake quantisers' observers and scales as saved (a QAT run resumes as a QAT run)."""
        if "qat" not in state:
            raise TrainError(f"--resume --qat: {path} is not a QAT run's state; resume without --qat")
        self.qat.quantisers.load_state_dict(state["qat"])
        self.qat.on_step(self.step)

    def _apply_schedule(self) -> None:
        """This run's --lr, --backbone-lr-mult and --steps on a resumed optimizer: the saved scheduler
        keeps the base rates it started with, so set them and the current rates from this config."""
        factor = lr_factor(self.scheduler.last_epoch, self.tc)
        bases = [g["lr"] for g in self._param_groups()]  # the groups' order and base rates
        self.scheduler.base_lrs = bases
        for group, base in zip(self.optimizer.param_groups, bases):
            group["initial_lr"] = base
            group["lr"] = base * factor

    def _same_model_config(self, saved: str) -> bool:
        """The saved config read as a checkpoint's would be (fields added since default), then compared
        without the init-only fields (sparc.config.INIT_ONLY_FIELDS)."""
        try:
            then = SpaRCConfig.from_dict(json.loads(saved)).architecture()
        except (ValueError, ConfigError):
            return False
        return json.dumps(then, sort_keys=True) == json.dumps(self.cfg.architecture(), sort_keys=True)

    # ------------------------------------------------------------------ the loop

    def run(self, until: int | None = None) -> TrainResult:
        """Steps up to tc.steps (or `until`, to stop early as an interruption would)."""
        from tqdm import tqdm

        tc, start = self.tc, time.perf_counter()
        stop = tc.steps if until is None else min(until, tc.steps)
        if self.step == 0:
            write_log(tc.log_path, [])
        bar = tqdm(
            total=tc.steps, initial=self.step, disable=not tc.progress, unit="step", dynamic_ncols=True
        )
        plot = None
        try:
            while self.step < stop:
                rec = self.train_step()
                self.records.append(rec)
                with open(tc.log_path, "a", encoding="utf-8") as f:
                    f.write(json.dumps(rec.to_dict()) + "\n")
                bar.set_postfix(loss=f"{rec.loss:.3f}", lr=f"{rec.lr:.1e}")
                bar.update(1)
                if self.step % tc.checkpoint_every == 0 or self.step == tc.steps:
                    self.save()
                    if tc.plot:
                        plot = plot_losses(self.records, f"{tc.log_path}.png")
        finally:
            bar.close()
        last = self.records[-1].loss if self.records else float("nan")
        return TrainResult(
            tc.out, self.step, time.perf_counter() - start, last, tc.log_path, plot, records=self.records
        )


def train(tc: TrainConfig, resume: bool = False, evaluate: bool = True) -> TrainResult:
    """Train, checkpoint and (with tc.val_split and `evaluate`) evaluate; sparc-train's library entry.

    `evaluate=False` still checks the val split before any step (sparc-train --publish scores the
    published weights instead)."""
    trainer = Trainer(tc)
    if tc.val_split:  # a bad val split is an error before any step too
        from sparc.train.data import open_source

        open_source(tc.val_data, tc.version, tc.val_split, trainer.cfg)
    if resume:
        trainer.resume()
    result = trainer.run()
    if tc.val_split and evaluate:
        from sparc.train.evaluate import evaluate as score

        result.evaluation = score(
            trainer.model, tc.val_data, tc.version, tc.val_split, out_dir=f"{tc.out}.eval", device=tc.device
        )
    return result
