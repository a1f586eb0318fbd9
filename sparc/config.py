"""Typed model configuration and the paper's variants as presets.

One dataclass, `SpaRCConfig`, describes a whole model; variants are presets of it (never subclasses).
Values come from the paper (supplementary "Model Configurations" and "Radar Backbone Settings"); values
the paper does not give are named fields carrying the parent method's value, with a comment saying so.

This module is torch-free: the runtime reads configs back from an export manifest.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from sparc.errors import ModelError

NUSCENES_CLASSES = (
    "car",
    "truck",
    "construction_vehicle",
    "bus",
    "trailer",
    "barrier",
    "motorcycle",
    "bicycle",
    "pedestrian",
    "traffic_cone",
)
TRUCKSCENES_CLASSES = (
    "car",
    "truck",
    "bus",
    "trailer",
    "other_vehicle",
    "pedestrian",
    "motorcycle",
    "bicycle",
    "traffic_cone",
    "barrier",
    "animal",
    "traffic_sign",
)
NUSCENES_CAMERAS = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_BACK_RIGHT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_FRONT_LEFT",
)
TRUCKSCENES_CAMERAS = ("CAMERA_LEFT_FRONT", "CAMERA_LEFT_BACK", "CAMERA_RIGHT_FRONT", "CAMERA_RIGHT_BACK")

RESNET_DEPTHS = (18, 34, 50, 101)
RADAR_MODES = ("ptv3", "neighbour")
SERIAL_ORDERS = ("z", "z-trans", "hilbert", "hilbert-trans")


class ConfigError(ModelError, ValueError):
    """A configuration value is out of range or inconsistent; the message names the field."""


@dataclass(frozen=True)
class RadarEncoderConfig:
    """Reduced Point Transformer V3 (paper table "Radar Backbone Settings").

    `num_stages` is the variant's "R Blocks": the U-Net uses the first `num_stages` entries of the
    per-stage tuples (4 = the whole table).
    """

    mode: str = "ptv3"  # "ptv3" (serialized patch attention) | "neighbour" (Tiny: no serialization)
    in_channels: int = 7  # x, y, z, rcs, vx_comp, vy_comp, dt
    grid_size: float = 0.05  # metres; the paper's "sample resolution"
    orders: tuple[str, ...] = SERIAL_ORDERS  # block i uses orders[i % len(orders)]
    shuffle_orders: bool = True  # training only; inference uses the fixed order above (deterministic export)
    embed_channels: int = 32
    embed_depth: int = 2  # Linear+LN+GELU layers of the point embedding stem
    num_stages: int = 4
    enc_depths: tuple[int, ...] = (1, 1, 1, 1)
    enc_channels: tuple[int, ...] = (32, 64, 128, 256)
    # The paper lists [1, 2, 4, 8, 16] for four stages (PTv3's five-stage default); the first four are used.
    enc_heads: tuple[int, ...] = (1, 2, 4, 8)
    enc_patch_size: tuple[int, ...] = (64, 64, 64, 64)
    dec_depths: tuple[int, ...] = (1, 1, 1, 1)
    dec_channels: tuple[int, ...] = (64, 64, 64, 128)
    dec_heads: tuple[int, ...] = (4, 4, 4, 8)
    dec_patch_size: tuple[int, ...] = (64, 64, 64, 64)
    pool_stride: int = 2  # grid pooling stride between stages
    mlp_ratio: float = 4.0
    qkv_bias: bool = True
    drop_path: float = 0.3  # training only
    cpe_neighbours: int = 16  # kNN size of the plain-torch conditional positional encoding (xCPE stand-in)
    # Tiny ("neighbour" mode, FRNet-style): one hierarchical aggregation level of direct neighbours.
    neighbour_k: int = 16
    neighbour_channels: int = 64

    @property
    def out_channels(self) -> int:
        """Channels of `radar_feats` (the U-Net's last decoder stage = dec_channels[0])."""
        if self.mode == "neighbour":
            return self.neighbour_channels
        return self.dec_channels[0] if self.num_stages > 1 else self.enc_channels[0]


# Config fields that only set initial weights: two configs that differ only in them describe the same model.
INIT_ONLY_FIELDS = ("rar_alpha_init",)
# Switches whose True adds parameters initialised so the model computes what it did without them, each
# with the name part of those parameters: a checkpoint trained without one can start (--init) a run
# with it, the new parameters as initialised.
ADDITIVE_FIELDS = {"rar_offsets": ".offset_proj."}


@dataclass(frozen=True)
class SpaRCConfig:
    name: str = "base"
    # --- camera stream ---
    backbone_depth: int = 50  # ResNet depth (18 / 50 / 101)
    image_size: tuple[int, int] = (256, 704)  # network input (H, W); multiples of 32
    num_cams: int = 6
    camera_names: tuple[str, ...] = NUSCENES_CAMERAS  # fixed camera order of the image batch
    embed_dims: int = 256  # FPN and decoder width
    fpn_strides: tuple[int, ...] = (16, 32)
    # --- radar ---
    radar: RadarEncoderConfig = field(default_factory=RadarEncoderConfig)
    max_radar_points: int = 2048  # static radar slot count P (RCTrans' limit); more points are reduced
    radar_sweeps: int = 6  # sweeps accumulated per radar (nuScenes default)
    rcs_norm: tuple[float, float] = (4.783, 7.576)  # (mean, std) of rcs, CRN's normalisation
    # --- sparse frustum fusion ---
    sff_k: int = 16  # radar points per image column
    sff_heads: int = 8
    sff_depth_max: float = 60.0  # metres; depth embedding normalisation (not in the paper)
    # --- decoder ---
    num_decoder_layers: int = 6
    num_queries: int = 644  # learned 3D queries
    num_heads: int = 8
    ffn_dims: int = 2048  # StreamPETR's feed-forward width
    num_points: int = 13  # perspective sampling points per query (Far3D)
    num_groups: int = 8  # perspective aggregation groups (Far3D: 8 x 32 channels)
    # Views sampled per perspective-aggregation point: the best ones (visible first, then nearest the
    # image centre). nuScenes cameras overlap pairwise only, so 2 keeps every view a point is seen in;
    # a rig with more overlap needs more (the decoder counts, per frame, the points that lost a visible
    # view: `views_dropped`); 1 is SparseBEV's single view (half the gathered bytes). Not in the paper.
    max_views_per_point: int = 2
    lsa_k: int = 32  # neighbours in local self-attention (paper)
    # Initial distance penalty alpha of range-adaptive attention (the paper's learnable scalar; its init is
    # not in the paper). None: r_max / 2, a 1-logit drop per 2 m (SparseBEV-like locality). AdamW moves a
    # scalar by about lr per step, so alpha stays near its init for a whole run: at 1.0 the penalty spans
    # 1 logit over the full range and every radar point weighs alike (measured: 1.00 -> 1.03 in 1800 steps).
    # Init only (INIT_ONLY_FIELDS): a trained checkpoint's alpha is in its weights.
    rar_alpha_init: float | None = None
    rar_heads: int = 8
    # RAR also returns, per head, the attention-weighted offset of the radar points from the query's
    # reference point (metres), through a zero-initialised Linear into its output: RAR's values carry no
    # position, so without it a query cannot read where its returns lie relative to it, only what they
    # are. Not in the paper (ADDITIVE_FIELDS: off, the model and its graphs are the paper's).
    rar_offsets: bool = False
    # --- temporal memory (StreamPETR values; the paper does not give them) ---
    memory_len: int = 1024  # queue length L
    num_propagated: int = 256  # top-K pushed per frame; the first K memory entries also act as queries
    # --- head and decoding ---
    class_names: tuple[str, ...] = NUSCENES_CLASSES
    point_cloud_range: tuple[float, ...] = (-51.2, -51.2, -5.0, 51.2, 51.2, 3.0)
    post_center_range: tuple[float, ...] = (-61.2, -61.2, -10.0, 61.2, 61.2, 10.0)
    num_detections: int = 300  # NMS-free top-k over queries x classes
    reference_frame: str = "ego"  # frame of boxes and radar points: "ego" or a sensor channel, e.g. LIDAR_TOP

    def __post_init__(self) -> None:
        validate(self)

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    @property
    def rar_alpha0(self) -> float:
        """The initial RAR distance penalty (rar_alpha_init, or r_max / 2 when None)."""
        return self.r_max / 2.0 if self.rar_alpha_init is None else float(self.rar_alpha_init)

    def architecture(self) -> dict[str, Any]:
        """to_dict() without INIT_ONLY_FIELDS: what must agree between a checkpoint and a model for the
        weights to mean the same (--resume, --init)."""
        return {k: v for k, v in self.to_dict().items() if k not in INIT_ONLY_FIELDS}

    @property
    def r_max(self) -> float:
        """Maximum detection range used to normalise the RAR distance penalty (metres)."""
        pcr = self.point_cloud_range
        return float(max(abs(v) for v in (pcr[0], pcr[1], pcr[3], pcr[4])))

    def feature_sizes(self) -> list[tuple[int, int]]:
        """(H, W) of each FPN level."""
        h, w = self.image_size
        return [(h // s, w // s) for s in self.fpn_strides]

    def replace(self, **changes: Any) -> SpaRCConfig:
        """A copy with fields changed; `radar=dict(...)` updates radar fields."""
        if isinstance(changes.get("radar"), dict):
            changes["radar"] = dataclasses.replace(self.radar, **changes["radar"])
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return _plain(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SpaRCConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown config fields {sorted(unknown)}; known: {sorted(known)}")
        d = dict(d)
        if "max_views_per_point" not in d:  # a config from before the field: the cap it replaced
            d["max_views_per_point"] = min(cls.max_views_per_point, d.get("num_cams", cls.num_cams))
        radar = d.pop("radar", {})
        radar_known = {f.name for f in dataclasses.fields(RadarEncoderConfig)}
        if set(radar) - radar_known:
            raise ConfigError(f"unknown radar config fields {sorted(set(radar) - radar_known)}")
        radar_cfg = RadarEncoderConfig(**{k: _tuple(v) for k, v in radar.items()})
        return cls(radar=radar_cfg, **{k: _tuple(v) for k, v in d.items()})


def _tuple(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


def validate(cfg: SpaRCConfig) -> None:
    """Raises ConfigError naming the first bad field."""
    r = cfg.radar
    _check(
        cfg.backbone_depth in RESNET_DEPTHS,
        f"backbone_depth={cfg.backbone_depth}: use one of {RESNET_DEPTHS}",
    )
    h, w = cfg.image_size
    _check(
        h > 0 and w > 0 and h % 32 == 0 and w % 32 == 0,
        f"image_size={cfg.image_size}: height and width must be positive multiples of 32",
    )
    _check(
        cfg.num_cams == len(cfg.camera_names),
        f"num_cams={cfg.num_cams} but camera_names has {len(cfg.camera_names)} entries",
    )
    _check(tuple(cfg.fpn_strides) == (16, 32), f"fpn_strides={cfg.fpn_strides}: only (16, 32) is supported")
    _check(cfg.embed_dims % cfg.num_heads == 0, "embed_dims must be divisible by num_heads")
    _check(cfg.embed_dims % cfg.num_groups == 0, "embed_dims must be divisible by num_groups")
    _check(
        cfg.embed_dims % cfg.sff_heads == 0 and cfg.embed_dims % cfg.rar_heads == 0,
        "embed_dims must be divisible by sff_heads and rar_heads",
    )
    _check(cfg.num_decoder_layers >= 1, "num_decoder_layers must be >= 1")
    _check(
        1 <= cfg.max_views_per_point <= cfg.num_cams,
        f"max_views_per_point={cfg.max_views_per_point}: views sampled per perspective-aggregation "
        f"point must be in 1..num_cams={cfg.num_cams}",
    )
    _check(cfg.num_queries >= 1, "num_queries must be >= 1")
    _check(
        cfg.rar_alpha_init is None or (math.isfinite(cfg.rar_alpha_init) and cfg.rar_alpha_init >= 0),
        f"rar_alpha_init={cfg.rar_alpha_init} must be >= 0 (or None: r_max / 2)",
    )
    _check(
        0 < cfg.num_propagated <= cfg.memory_len,
        f"num_propagated={cfg.num_propagated} must be in 1..memory_len={cfg.memory_len}",
    )
    _check(
        1 <= cfg.lsa_k <= cfg.num_queries + cfg.memory_len,
        f"lsa_k={cfg.lsa_k} must be in 1..num_queries+memory_len",
    )
    _check(1 <= cfg.sff_k <= cfg.max_radar_points, "sff_k must be in 1..max_radar_points")
    _check(cfg.max_radar_points >= 1, "max_radar_points must be >= 1")
    _check(
        1 <= cfg.num_detections <= cfg.num_queries * cfg.num_classes,
        "num_detections must be in 1..num_queries*num_classes",
    )
    _check(
        len(cfg.point_cloud_range) == 6 and len(cfg.post_center_range) == 6,
        "point_cloud_range and post_center_range need 6 values (xmin, ymin, zmin, xmax, ymax, zmax)",
    )
    pcr = cfg.point_cloud_range
    _check(all(pcr[i] < pcr[i + 3] for i in range(3)), f"point_cloud_range={pcr}: min must be below max")
    _check(r.mode in RADAR_MODES, f"radar.mode={r.mode!r}: use one of {RADAR_MODES}")
    _check(all(o in SERIAL_ORDERS for o in r.orders), f"radar.orders={r.orders}: use {SERIAL_ORDERS}")
    _check(r.grid_size > 0, "radar.grid_size must be > 0")
    for name in (
        "enc_depths",
        "enc_channels",
        "enc_heads",
        "enc_patch_size",
        "dec_depths",
        "dec_channels",
        "dec_heads",
        "dec_patch_size",
    ):
        _check(
            len(getattr(r, name)) >= r.num_stages,
            f"radar.{name} has {len(getattr(r, name))} entries, fewer than num_stages={r.num_stages}",
        )
    _check(1 <= r.num_stages <= 4, f"radar.num_stages={r.num_stages}: must be in 1..4")
    _check(r.in_channels == 7, "radar.in_channels must be 7 (x, y, z, rcs, vx_comp, vy_comp, dt)")


def _tiny_radar() -> RadarEncoderConfig:
    return RadarEncoderConfig(mode="neighbour", num_stages=2)


PRESETS: dict[str, SpaRCConfig] = {}


def _register(cfg: SpaRCConfig) -> None:
    PRESETS[cfg.name] = cfg


_register(
    SpaRCConfig(name="tiny", backbone_depth=18, num_decoder_layers=4, num_queries=300, radar=_tiny_radar())
)
_register(
    SpaRCConfig(
        name="small",
        backbone_depth=50,
        num_decoder_layers=4,
        num_queries=300,
        radar=RadarEncoderConfig(num_stages=2),
    )
)
_register(
    SpaRCConfig(
        name="base",
        backbone_depth=50,
        num_decoder_layers=6,
        num_queries=644,
        radar=RadarEncoderConfig(num_stages=3),
    )
)
_register(
    SpaRCConfig(
        name="large",
        backbone_depth=101,
        num_decoder_layers=6,
        num_queries=644,
        image_size=(512, 1408),
        radar=RadarEncoderConfig(num_stages=4),
    )
)
# TruckScenes (paper): range +-152.4 m, queries scaled linearly to 1800, 12 classes, 4 cameras, 4D radar.
_register(
    SpaRCConfig(
        name="truckscenes",
        backbone_depth=50,
        num_decoder_layers=6,
        num_queries=1800,
        num_cams=4,
        camera_names=TRUCKSCENES_CAMERAS,
        class_names=TRUCKSCENES_CLASSES,
        point_cloud_range=(-152.4, -152.4, -5.0, 152.4, 152.4, 5.0),  # z range: not in the paper
        post_center_range=(-162.4, -162.4, -10.0, 162.4, 162.4, 10.0),
        max_radar_points=4096,  # 6 4D radars return far more points than nuScenes' 5
        sff_depth_max=160.0,
        radar=RadarEncoderConfig(num_stages=3),
    )
)


def get_config(name: str, **overrides: Any) -> SpaRCConfig:
    """A preset by name, optionally with fields changed (`radar=dict(...)` for radar fields)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown variant {name!r}; choose one of {sorted(PRESETS)}")
    cfg = PRESETS[name]
    return cfg.replace(**overrides) if overrides else cfg


def reduced_config(name: str, **overrides: Any) -> SpaRCConfig:
    """A small, fast config of a preset for tests and validation: the same structure, small sizes."""
    base = get_config(name)
    small = dict(
        image_size=(64, 192),
        num_queries=min(base.num_queries, 40),
        memory_len=48,
        num_propagated=16,
        ffn_dims=128,
        max_radar_points=256,
        lsa_k=8,
        num_detections=50,
    )
    small.update(overrides)
    return base.replace(**small)
