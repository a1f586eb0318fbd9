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
    steps: int = 1000  # optimizer steps; one step = one keyframe of each of `streams` scene streams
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
    # --- query denoising (sparc.train.denoising; StreamPETR's configs: scalar=10, noise_scale=1.0,
    # split=0.75, dn_weight=1.0, groups capped at num_query // max boxes per frame) ---
    dn_groups: int = 10  # noisy copies of the ground truth per frame as extra queries; 0 = no denoising
    dn_noise_scale: float = 1.0  # centre noise, a fraction of the box's half extent per axis
    dn_split: float = 0.75  # a copy whose unit noise vector's norm is above this is a negative
    dn_weight: float = 1.0  # weight of the denoising losses against the matching ones
    # StreamPETR's cap: at most num_queries // G groups for G boxes (denoising queries never outnumber
    # the matching ones); False = always dn_groups
    dn_cap_groups: bool = True
    # --- RAR distance penalty alpha (sparc.modules.rar; one scalar per layer, as in the paper) ---
    # alpha gets its own AdamW group at lr x this, without weight decay: at the shared lr AdamW moves a
    # scalar initialised at r_max / 2 by ~lr per step, so it never left its init. None = the old recipe
    # (alpha in the main group). Checkpoints are unchanged: the parameter and its name stay.
    rar_alpha_lr_mult: float | None = 50.0
    rar_alpha_min: float = 0.0  # alpha clamped to >= this after each step (< 0 favours far points)
    # RAR's offset projections (the model's rar_offsets) train at lr x this: zero-initialised, at the
    # shared lr (peak 1e-4) they grew to a mean |w| of 0.0015 in 600 steps, a 0.02 change to a unit-scale
    # residual, so the queries never used where their returns lie. No effect without rar_offsets.
    rar_offsets_lr_mult: float = 10.0
    # --- streams and gradient accumulation ---
    # Scene streams trained side by side, each with its own decoder memory (StreamPETR's batch of
    # streams): one optimizer step = one keyframe of each stream, the mean of their losses. 1 = one stream.
    streams: int = 1
    # --- augmentation (sparc.train.augment; StreamPETR: ResizeCropFlipRotImage, GlobalRotScaleTransImage) ---
    augment: bool = True  # False: no image or BEV augmentation (the values below are ignored)
    # image resize factor range on the network input (StreamPETR's resize_lim 0.38-0.55 around its 0.44
    # network scale is 0.86-1.25); the crop offset is uniform in the slack, padding is black
    image_scale_range: tuple[float, float] = (0.9, 1.1)
    image_flip_prob: float = 0.5  # per camera: horizontal flip (StreamPETR's rand_flip)
    bev_rot_range: float = 0.3925  # radians, uniform +- (StreamPETR's rot_range)
    bev_scale_range: tuple[float, float] = (0.95, 1.05)  # StreamPETR's scale_ratio_range
    bev_flip_prob: float = 0.5  # per axis (x, y); not in StreamPETR's recipe (mmdet3d's RandomFlip3D)
    # --- sensor dropout (sparc.train.dropout): what the runtime's degraded frames look like ---
    drop_radar_prob: float = 0.1  # per frame: every radar sweep emptied (the radar branch sees padding)
    drop_radar_sensor_prob: float = 0.05  # per radar per frame: one radar's sweeps removed
    # per camera per frame: the image zero-filled with its ego2img kept, as the runtime fills an
    # unreadable camera (runtime/preprocess/camera.py)
    drop_camera_prob: float = 0.05
    # --- data ---
    min_box_points: int = 1  # keep boxes with num_lidar_pts + num_radar_pts >= this (mmdet3d's valid_flag)
    cache_frames: int = 64  # preprocessed frames kept in memory (a small split is read from disk once)
    freeze_bn: bool = True  # backbone BatchNorm in eval mode (StreamPETR's norm_eval; batch 1 of 6 views)
    # With freeze_bn=False: before publishing, the backbone's BatchNorm statistics are re-estimated over
    # this many training frames drawn round-robin over recordings and scenes (both image styles), not
    # left at the last scenes trained (momentum 0.1 over one frame's views); 0 = keep the running stats
    bn_reestimate_frames: int = 64
    # --- quantisation-aware fine-tuning (sparc.train.qat): fake quantisation where the export's INT8
    # rung quantises (the camera backbone's Convs); needs `init` and frozen BatchNorm ---
    qat: bool = False
    qat_freeze_observers_after: int = 300  # steps; then the activation scales stop moving
    qat_observer_momentum: float = 0.05  # EMA factor of the activation observers' min/max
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
        self._check_recipe()
        self._check_qat()
        if len(self.code_weights) != 10:
            raise TrainError(f"code_weights has {len(self.code_weights)} entries; the box code has 10")
        self.code_weights = tuple(float(w) for w in self.code_weights)
        if not isinstance(self.data, str):
            self.data = tuple(str(d) for d in self.data)
            if len(self.data) == 1:
                self.data = self.data[0]

    def _check_recipe(self) -> None:
        """Probabilities in [0, 1], ranges ordered and positive, at least one stream."""
        from sparc.train.errors import TrainError

        probs = ("image_flip_prob", "bev_flip_prob", "drop_radar_prob", "drop_radar_sensor_prob")
        for name in (*probs, "drop_camera_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise TrainError(f"{name}={getattr(self, name)}: a probability in [0, 1]")
        for name in ("image_scale_range", "bev_scale_range"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not 0 < lo <= hi:
                raise TrainError(f"{name}={getattr(self, name)}: give (low, high) with 0 < low <= high")
            setattr(self, name, (lo, hi))
        if self.streams < 1 or self.bn_reestimate_frames < 0:
            raise TrainError(
                f"streams={self.streams}, bn_reestimate_frames={self.bn_reestimate_frames}: "
                "streams must be >= 1 and bn_reestimate_frames >= 0"
            )
        if not self.rar_offsets_lr_mult > 0:
            raise TrainError(f"rar_offsets_lr_mult={self.rar_offsets_lr_mult}: a positive factor")
        if self.rar_alpha_lr_mult is not None and not self.rar_alpha_lr_mult > 0:
            raise TrainError(f"rar_alpha_lr_mult={self.rar_alpha_lr_mult}: a positive factor, or None")

    def _check_qat(self) -> None:
        """QAT fine-tunes a trained checkpoint with BatchNorm frozen (its statistics are what the export
        writes next to each quantised Conv)."""
        from sparc.train.errors import TrainError

        if not self.qat:
            return
        if not self.init or not self.freeze_bn:
            raise TrainError(
                f"qat needs init (a trained checkpoint; got {self.init!r}) and frozen BatchNorm "
                f"(freeze_bn={self.freeze_bn}): pass --init CHECKPOINT and leave out --train-bn"
            )
        if self.qat_freeze_observers_after < 0 or not 0 < self.qat_observer_momentum <= 1:
            raise TrainError(
                f"qat_freeze_observers_after={self.qat_freeze_observers_after} must be >= 0 and "
                f"qat_observer_momentum={self.qat_observer_momentum} in (0, 1]"
            )

    def qat_settings(self):
        """The sparc.train.qat.QATSettings of this run (None without qat)."""
        from sparc.train.qat import QATSettings

        if not self.qat:
            return None
        return QATSettings(
            freeze_observers_after=self.qat_freeze_observers_after,
            observer_momentum=self.qat_observer_momentum,
        )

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
        d["image_scale_range"] = list(self.image_scale_range)
        d["bev_scale_range"] = list(self.bev_scale_range)
        d["data"] = self.data if isinstance(self.data, str) else list(self.data)
        return d
