"""The three graph interfaces, declared once (docs/architecture.md, "The three graphs").

The exporter names graph inputs/outputs from these specs, the manifest records them, the runtime
builds its feeds and its state from them, and the tests check all three against them. Torch-free.

Conventions (batch size 1, static shapes):
- `N` cameras, `P` radar slots (`max_radar_points`), `M` memory slots (`memory_len`), `D` detections.
- Radar points are (x, y, z, rcs, vx_comp, vy_comp, dt) in the reference frame; padded slots are
  zero and `radar_valid` is False there.
- `ego2img[n]` maps a homogeneous reference-frame point to pixels of the *network input* of camera n
  (after resize and crop): (u*z, v*z, z, 1) = ego2img @ (x, y, z, 1).
- The memory state is stored in the current reference frame. Before a frame the decoder moves it by
  `ego_delta` (previous reference frame -> current reference frame), ages it by `dt` (seconds) and
  multiplies it by `prev_exists` (0 at a scene start). Outputs `new_<state>` replace the state.
- `mem_pose[i]` is the accumulated transform from the frame where entry i was stored to the current
  frame (identity when stored); it feeds the motion-aware layer norm.
"""

from __future__ import annotations

from dataclasses import dataclass

from sparc.config import SpaRCConfig

GRAPH_NAMES = ("camera_backbone", "radar_encoder", "fusion_decoder")
PRECISIONS = ("fp32", "fp16", "int8")
DEFAULT_PRECISIONS = ("fp32", "fp16")  # sparc-export without --precision; int8 on request
# The decoder's per-frame counter of perspective-aggregation points that lost a visible view (the
# `max_views_per_point` cap); the runtime reports it per frame. Counters are compared in export
# validation but do not gate it: a sampling point on a view's border may tip either way in rounding.
VIEWS_DROPPED = "views_dropped"
COUNTER_OUTPUTS = (VIEWS_DROPPED,)


@dataclass(frozen=True)
class TensorSpec:
    name: str
    shape: tuple[int, ...]
    dtype: str  # numpy dtype name: uint8, bool, int32, int64, float32, float16
    doc: str = ""
    state: str | None = None  # for a state input: "zeros" or "identity" (its initial value); outputs: None
    state_of: str | None = None  # for a state output: the input it replaces next frame

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "shape": list(self.shape),
            "dtype": self.dtype,
            "doc": self.doc,
            "state": self.state,
            "state_of": self.state_of,
        }


@dataclass(frozen=True)
class GraphSpec:
    name: str
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]

    @property
    def input_names(self) -> list[str]:
        return [t.name for t in self.inputs]

    @property
    def output_names(self) -> list[str]:
        return [t.name for t in self.outputs]

    @property
    def state_inputs(self) -> list[TensorSpec]:
        return [t for t in self.inputs if t.state is not None]

    def state_pairs(self) -> list[tuple[str, str]]:
        """(state input name, output name that replaces it next frame)."""
        return [(t.state_of, t.name) for t in self.outputs if t.state_of is not None]

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "inputs": [t.to_dict() for t in self.inputs],
            "outputs": [t.to_dict() for t in self.outputs],
        }


def feature_dtype(precision: str) -> str:
    """dtype of the feature tensors passed between graphs (geometry and state stay float32)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision={precision!r}: use one of {PRECISIONS}")
    return "float16" if precision == "fp16" else "float32"


MEMORY_STATE = (
    # name, per-slot shape, initial value, doc
    ("mem_embed", ("C",), "zeros", "query embeddings of the memory queue"),
    ("mem_ref", (3,), "zeros", "reference points (metres, current reference frame)"),
    ("mem_vel", (2,), "zeros", "velocities (m/s, current reference frame)"),
    ("mem_age", (1,), "zeros", "seconds since the entry was stored"),
    ("mem_pose", (4, 4), "zeros", "transform from the entry's frame to the current frame"),
)


def _memory_specs(cfg: SpaRCConfig) -> tuple[list[TensorSpec], list[TensorSpec]]:
    ins, outs = [], []
    for name, shape, init, doc in MEMORY_STATE:
        shp = (cfg.memory_len, *(cfg.embed_dims if s == "C" else s for s in shape))
        ins.append(TensorSpec(name, shp, "float32", doc, state=init))
        outs.append(TensorSpec(f"new_{name}", shp, "float32", f"{doc}, after this frame", state_of=name))
    return ins, outs


def camera_backbone_spec(cfg: SpaRCConfig, precision: str = "fp32") -> GraphSpec:
    n, (h, w) = cfg.num_cams, cfg.image_size
    fd = feature_dtype(precision)
    (h16, w16), (h32, w32) = cfg.feature_sizes()
    return GraphSpec(
        "camera_backbone",
        inputs=(TensorSpec("images", (n, h, w, 3), "uint8", "BGR images in camera_names order"),),
        outputs=(
            TensorSpec("img_feats_s16", (n, cfg.embed_dims, h16, w16), fd, "FPN level, stride 16"),
            TensorSpec("img_feats_s32", (n, cfg.embed_dims, h32, w32), fd, "FPN level, stride 32"),
        ),
    )


def radar_index_specs(cfg: SpaRCConfig) -> tuple[TensorSpec, ...]:
    """The radar encoder's int32 index inputs, made by the torch-free radar preprocessing
    (sparc.runtime.preprocess.radar_order) because their codes need more than 32 bits.

    L = U-Net levels (radar.num_stages; Tiny: 1), O = serialization orders (radar.orders; Tiny: z only).
    """
    p, r = cfg.max_radar_points, cfg.radar
    if r.mode == "neighbour":
        return (
            TensorSpec("radar_perm", (1, 1, p), "int32", "z-order: sorted position -> slot, valid first"),
        )
    levels, orders = r.num_stages, len(r.orders)
    specs = [
        TensorSpec(
            "radar_perm", (levels, orders, p), "int32", "per level and order: sorted position -> slot"
        ),
        TensorSpec("radar_inverse", (levels, orders, p), "int32", "per level and order: slot -> position"),
    ]
    if levels > 1:
        specs.append(
            TensorSpec(
                "radar_pool", (levels - 1, p), "int32", "level l -> l+1: representative slot of each slot"
            )
        )
    return tuple(specs)


RADAR_INDEX_INPUTS = ("radar_perm", "radar_inverse", "radar_pool")  # every name radar_index_specs uses


def radar_encoder_spec(cfg: SpaRCConfig, precision: str = "fp32") -> GraphSpec:
    p = cfg.max_radar_points
    return GraphSpec(
        "radar_encoder",
        inputs=(
            TensorSpec("radar_points", (p, 7), "float32", "x, y, z, rcs, vx_comp, vy_comp, dt; zero padded"),
            TensorSpec("radar_valid", (p,), "bool", "True for real points"),
            *radar_index_specs(cfg),
        ),
        outputs=(
            TensorSpec(
                "radar_feats",
                (p, cfg.radar.out_channels),
                feature_dtype(precision),
                "per-point features; zero in padded slots",
            ),
        ),
    )


def fusion_decoder_spec(cfg: SpaRCConfig, precision: str = "fp32") -> GraphSpec:
    cam = camera_backbone_spec(cfg, precision)
    rad = radar_encoder_spec(cfg, precision)
    mem_in, mem_out = _memory_specs(cfg)
    d = cfg.num_detections
    inputs = (
        *cam.outputs,
        *rad.outputs,
        *rad.inputs[:2],  # radar_points, radar_valid (the index inputs are the encoder's only)
        TensorSpec("ego2img", (cfg.num_cams, 4, 4), "float32", "reference frame -> network-input pixels"),
        *mem_in,
        TensorSpec("ego_delta", (4, 4), "float32", "previous reference frame -> current reference frame"),
        TensorSpec("dt", (1,), "float32", "seconds since the previous frame"),
        TensorSpec("prev_exists", (1,), "float32", "0 at a scene start (memory zeroed), else 1"),
    )
    outputs = (
        TensorSpec("scores", (d,), "float32", "sigmoid class score, descending"),
        TensorSpec("labels", (d,), "int64", "index into class_names"),
        TensorSpec("boxes", (d, 9), "float32", "x, y, z, w, l, h, yaw, vx, vy in the reference frame"),
        TensorSpec("box_valid", (d,), "bool", "centre inside post_center_range"),
        TensorSpec(
            VIEWS_DROPPED,
            (1,),
            "int64",
            "perspective-aggregation sampling points (all layers, valid queries) visible in more "
            "views than max_views_per_point: each lost a visible view",
        ),
        *mem_out,
    )
    return GraphSpec("fusion_decoder", inputs, outputs)


def graph_specs(cfg: SpaRCConfig, precision: str = "fp32") -> dict[str, GraphSpec]:
    return {
        "camera_backbone": camera_backbone_spec(cfg, precision),
        "radar_encoder": radar_encoder_spec(cfg, precision),
        "fusion_decoder": fusion_decoder_spec(cfg, precision),
    }


# --- radar shape buckets -----------------------------------------------
# The radar encoder and the fusion decoder are also exported for a few radar slot counts below
# `max_radar_points`; the runtime runs the smallest bucket that holds a frame's valid points (valid
# points first, zero padding after), and the full-size graphs when none does. A bucket's interface is
# the full one with P = the bucket's size; the camera backbone does not depend on P.
BUCKET_GRAPHS = ("radar_encoder", "fusion_decoder")
# Candidates of the default set: from 512 slots up each size is at most 1.5x the one below, so a
# frame's padded slots stay under a third of its radar work (the decoder's radar attention grows with
# the slots: tiny's OpenVINO decoder at a frame's 1,250 points ran ~12% faster at 1,536 slots than at
# 2,048); below 256 slots the radar work is small beside perspective aggregation.
BUCKET_SIZES = (256, 512, 768, 1024, 1536, 2048)


def default_radar_buckets(cfg: SpaRCConfig) -> tuple[int, ...]:
    """The BUCKET_SIZES below the config's max_radar_points (nuScenes 2048: 256, 512, 768, 1024, 1536)."""
    return tuple(b for b in BUCKET_SIZES if cfg.sff_k <= b < cfg.max_radar_points)


def check_radar_buckets(cfg: SpaRCConfig, sizes) -> tuple[int, ...]:
    """Sorted, unique bucket sizes; max_radar_points itself is the full-size graph (dropped here).
    ConfigError for a size outside sff_k..max_radar_points."""
    from sparc.config import ConfigError

    out = sorted({int(s) for s in sizes} - {cfg.max_radar_points})
    bad = [s for s in out if not cfg.sff_k <= s < cfg.max_radar_points]
    if bad:
        raise ConfigError(
            f"radar buckets {bad}: each must hold at least sff_k={cfg.sff_k} and fewer than "
            f"max_radar_points={cfg.max_radar_points} slots (the full-size graphs hold those)"
        )
    return tuple(out)


def bucket_config(cfg: SpaRCConfig, points: int) -> SpaRCConfig:
    """The config whose graphs have `points` radar slots (same weights: no parameter depends on P)."""
    return cfg if points == cfg.max_radar_points else cfg.replace(max_radar_points=int(points))


def radar_bucket(num_valid: int, buckets, full: int) -> int:
    """The smallest bucket that holds `num_valid` points, `full` (max_radar_points) when none does."""
    return min((b for b in buckets if b >= num_valid), default=full)


def initial_state(spec: GraphSpec) -> dict:
    """Numpy arrays for every state input of `spec`, at their declared initial value."""
    import numpy as np

    state = {}
    for t in spec.state_inputs:
        arr = np.zeros(t.shape, dtype=t.dtype)
        if t.state == "identity":
            arr[...] = np.eye(t.shape[-1], dtype=t.dtype)
        state[t.name] = arr
    return state
