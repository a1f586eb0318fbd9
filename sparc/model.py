"""The SpaRC model: the three exported stage modules composed into one pure function.

`SpaRC.forward(frame, state) -> (detections, new_state)`; every tensor is named as in `sparc.spec`.
Export wraps the stage modules one by one (`model.stage(graph)`: `model.camera`, `model.radar`,
`model.decoder` for the graphs of `sparc.spec.GRAPH_NAMES`); it never re-implements them. The stage map
lives here only: export, validation, the torch reference and the benchmarks all ask the model.
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.config import SpaRCConfig, get_config
from sparc.errors import ModelError
from sparc.modules.camera_backbone import CameraBackbone
from sparc.modules.fusion_decoder import FusionDecoder
from sparc.modules.radar_encoder import RadarEncoder
from sparc.spec import GRAPH_NAMES, RADAR_INDEX_INPUTS, bucket_config, graph_specs, initial_state

# graph name (sparc.spec.GRAPH_NAMES) -> the SpaRC attribute holding the stage module exported as it
STAGE_ATTRS = {"camera_backbone": "camera", "radar_encoder": "radar", "fusion_decoder": "decoder"}
assert tuple(STAGE_ATTRS) == GRAPH_NAMES, "one stage module per graph, in graph order"


class UnknownStageError(ModelError, KeyError):
    """A stage name that is not one of sparc.spec.GRAPH_NAMES."""


class SpaRC(nn.Module):
    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        self.cfg = cfg
        self.camera = CameraBackbone(cfg)
        self.radar = RadarEncoder(cfg)
        self.decoder = FusionDecoder(cfg)
        self.specs = graph_specs(cfg)

    def forward(self, frame: dict[str, torch.Tensor], state: dict[str, torch.Tensor]):
        """frame: images, radar_points, radar_valid, the radar index inputs (radar_perm, ...; computed by
        the radar encoder when absent), ego2img, ego_delta, dt, prev_exists (spec names);
        state: the memory tensors. Returns (detections: scores/labels/boxes/box_valid, new state).
        A stage whose every output is already in `frame` (e.g. img_feats_s16/s32 computed once and shared
        by several runs of the same images) is not run again; its inputs may then be absent."""
        named = {**frame, **state}
        for graph, module in self.stages.items():
            spec = self.specs[graph]
            if all(o in named for o in spec.output_names):
                continue
            outs = module(*(named.get(n) if n in RADAR_INDEX_INPUTS else named[n] for n in spec.input_names))
            named.update(zip(spec.output_names, outs if isinstance(outs, (tuple, list)) else (outs,)))
        dec = self.specs["fusion_decoder"]
        new_state = {s_in: named[s_out] for s_in, s_out in dec.state_pairs()}
        states = set(new_state) | {o for _, o in dec.state_pairs()}
        return {n: named[n] for n in dec.output_names if n not in states}, new_state

    @property
    def stages(self) -> dict[str, nn.Module]:
        """{graph name: stage module} in sparc.spec.GRAPH_NAMES order (the data-flow order)."""
        return {graph: getattr(self, attr) for graph, attr in STAGE_ATTRS.items()}

    def stage(self, graph: str) -> nn.Module:
        """The stage module exported as `graph` ('camera_backbone', 'radar_encoder', 'fusion_decoder')."""
        if graph not in STAGE_ATTRS:
            raise UnknownStageError(f"no stage {graph!r}; the graphs are {', '.join(GRAPH_NAMES)}")
        return getattr(self, STAGE_ATTRS[graph])

    def initial_state(self) -> dict[str, torch.Tensor]:
        """Zeroed memory (as at a scene start), as torch tensors."""
        return {k: torch.from_numpy(v) for k, v in initial_state(self.specs["fusion_decoder"]).items()}


def build_model(variant: str | SpaRCConfig = "tiny", **overrides) -> SpaRC:
    """A SpaRC model (eval mode) from a preset name or a config, with optional field overrides."""
    cfg = variant if isinstance(variant, SpaRCConfig) else get_config(variant)
    if overrides:
        cfg = cfg.replace(**overrides)
    return SpaRC(cfg).eval()


def with_radar_points(model: SpaRC, points: int) -> SpaRC:
    """A model with `points` radar slots (a radar shape bucket, sparc.spec.bucket_config) sharing
    `model`'s parameters and buffers (no parameter depends on P, so they load strictly). Eval mode."""
    if points == model.cfg.max_radar_points:
        return model
    resized = SpaRC(bucket_config(model.cfg, points))
    resized.load_state_dict(model.state_dict(keep_vars=True), assign=True)  # the same tensors, no copy
    return resized.eval()
