"""TrainConfig: everything one training run depends on (the CLI fills it; tests build it directly).

Defaults follow StreamPETR's nuScenes recipe where SpaRC's own value is unknown (model_facts.md).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

PRECISIONS = ("fp32", "bf16")
DEVICES = ("cpu", "cuda")
# DETR3D/PETR's L1 code weights: (x, y, z, log w, log l, log h, sin, cos, vx, vy). StreamPETR uses
# [2, 2, 1, ..., 1] (centre x/y doubled, velocity at full weight); a field, so both can be tried.
DEFAULT_CODE_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)


@dataclass
class TrainConfig:
    variant: str = "tiny"  # a preset of sparc.config
    # DATAROOT of a nuScenes-format recording, or a tuple of them: the `split` scenes of each are pooled
    # (one radar format); `val_split` is read from the first (`val_data`)
    data: str | tuple[str, ...] = ""
    version: str = "v1.0-mini"  # table folder under DATAROOT
    split: str | None = None  # training split (splits.json or official); None = every scene
    val_split: str | None = None  # evaluated at the end; None = no evaluation
    out: str = "train.pt"  # checkpoint written every `checkpoint_every` steps and at the end
    init: str | None = None  # start from this checkpoint's weights (must be the same variant)
    steps: int = 1000  # optimizer steps; one step = one keyframe (batch 1, StreamPETR's streaming)
    lr: float = 2e-4  # AdamW peak learning rate (StreamPETR: 4e-4 at batch 16; we run batch 1)
    weight_decay: float = 0.01
    backbone_lr_mult: float = 0.25  # StreamPETR's lr multiplier of the image backbone
    warmup_steps: int = 500  # linear warm-up from warmup_ratio * lr (StreamPETR: 500 iterations, 1/3)
    warmup_ratio: float = 1.0 / 3.0
    min_lr_ratio: float = 1e-3  # cosine decay ends at lr * min_lr_ratio (StreamPETR's CosineAnnealing)
    grad_clip: float = 35.0  # max total gradient norm (StreamPETR)
    seed: int = 0  # weights init, frame order (scene permutation per epoch) and dropout
    device: str = "cpu"  # "cpu" | "cuda"
    precision: str = "fp32"  # "bf16": autocast of the forward (AMX CPUs, CUDA); losses stay float32
    checkpoint_every: int = 100  # steps between atomic checkpoints (and the train-state file)
    log: str | None = None  # JSONL, one record per step; None = OUT.log.jsonl
    reduced: bool = False  # sparc.config.reduced_config of the variant (tests, quick checks)
    model_overrides: dict[str, Any] = field(default_factory=dict)  # SpaRCConfig fields changed on top
    # --- losses and matching (StreamPETR / DETR3D) ---
    cls_weight: float = 2.0  # focal loss weight
    box_weight: float = 0.25  # L1 box-code loss weight
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    match_cls_weight: float = 2.0  # FocalLossCost weight of the Hungarian cost
    match_box_weight: float = 0.25  # BBox3DL1Cost weight of the Hungarian cost
    code_weights: tuple[float, ...] = DEFAULT_CODE_WEIGHTS
    # --- query denoising (sparc.train.denoising; StreamPETR: 10 groups, 0.4, 0.75) ---
    dn_groups: int = 5  # noisy copies of the ground truth per frame as extra queries; 0 = no denoising
    dn_noise_scale: float = 0.4  # centre noise, a fraction of the box's half extent per axis
    dn_split: float = 0.75  # a copy whose noise norm is above this is a negative (background target)
    dn_weight: float = 1.0  # weight of the denoising losses against the matching ones
    # --- data ---
    min_box_points: int = 1  # keep boxes with num_lidar_pts + num_radar_pts >= this (mmdet3d's valid_flag)
    cache_frames: int = 64  # preprocessed frames kept in memory (a small split is read from disk once)
    freeze_bn: bool = True  # backbone BatchNorm in eval mode (StreamPETR's norm_eval; batch 1 of 6 views)
    threads: int | None = None  # torch.set_num_threads; None = torch's default
    progress: bool = True  # tqdm bar on stderr
    plot: bool = True  # loss-curve PNG next to the log at every checkpoint

    def __post_init__(self) -> None:
        from sparc.train.errors import TrainError

        if self.precision not in PRECISIONS:
            raise TrainError(f"precision={self.precision!r}: use one of {PRECISIONS}")
        if self.device not in DEVICES:
            raise TrainError(f"device={self.device!r}: use one of {DEVICES}")
        if self.steps < 1 or self.checkpoint_every < 1:
            raise TrainError(
                f"steps={self.steps}, checkpoint_every={self.checkpoint_every}: both must be >= 1"
            )
        if self.dn_groups < 0 or self.dn_noise_scale < 0:
            raise TrainError(
                f"dn_groups={self.dn_groups}, dn_noise_scale={self.dn_noise_scale}: both must be >= 0"
            )
        if len(self.code_weights) != 10:
            raise TrainError(f"code_weights has {len(self.code_weights)} entries; the box code has 10")
        self.code_weights = tuple(float(w) for w in self.code_weights)
        if not isinstance(self.data, str):
            self.data = tuple(str(d) for d in self.data)
            if len(self.data) == 1:
                self.data = self.data[0]

    @property
    def roots(self) -> tuple[str, ...]:
        """The training recordings' DATAROOTs (one or more)."""
        return (self.data,) if isinstance(self.data, str) else tuple(self.data)

    @property
    def val_data(self) -> str:
        """The recording `val_split` is read from: the first of `data`."""
        return self.roots[0]

    @property
    def log_path(self) -> str:
        return self.log or f"{self.out}.log.jsonl"

    @property
    def state_path(self) -> str:
        """Optimizer, scheduler, RNG, memory and weights for --resume (written with the checkpoint)."""
        return f"{self.out}.trainstate.pt"

    def model_config(self):
        """The SpaRCConfig this run trains."""
        from sparc.config import get_config, reduced_config

        cfg = reduced_config(self.variant) if self.reduced else get_config(self.variant)
        return cfg.replace(**self.model_overrides) if self.model_overrides else cfg

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["code_weights"] = list(self.code_weights)
        d["data"] = self.data if isinstance(self.data, str) else list(self.data)
        return d
