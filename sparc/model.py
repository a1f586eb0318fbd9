"""The SpaRC model: the three exported stage modules composed into one pure function.

`SpaRC.forward(frame, state) -> (detections, new_state)`; every tensor is named as in `sparc.spec`.
Export wraps `model.camera`, `model.radar` and `model.decoder` one by one; it never re-implements them.
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.config import SpaRCConfig, get_config
from sparc.modules.camera_backbone import CameraBackbone
from sparc.modules.fusion_decoder import FusionDecoder
from sparc.modules.radar_encoder import RadarEncoder
from sparc.spec import graph_specs, initial_state


class SpaRC(nn.Module):
    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        self.cfg = cfg
        self.camera = CameraBackbone(cfg)
        self.radar = RadarEncoder(cfg)
        self.decoder = FusionDecoder(cfg)
        self.specs = graph_specs(cfg)

    def forward(self, frame: dict[str, torch.Tensor], state: dict[str, torch.Tensor]):
        """frame: images, radar_points, radar_valid, ego2img, ego_delta, dt, prev_exists (spec names);
        state: the memory tensors. Returns (detections: scores/labels/boxes/box_valid, new state)."""
        named = {**frame, **state}
        for graph, module in (("camera_backbone", self.camera), ("radar_encoder", self.radar),
                              ("fusion_decoder", self.decoder)):
            spec = self.specs[graph]
            outs = module(*(named[n] for n in spec.input_names))
            named.update(zip(spec.output_names, outs if isinstance(outs, (tuple, list)) else (outs,)))
        dec = self.specs["fusion_decoder"]
        new_state = {s_in: named[s_out] for s_in, s_out in dec.state_pairs()}
        states = set(new_state) | {o for _, o in dec.state_pairs()}
        return {n: named[n] for n in dec.output_names if n not in states}, new_state

    def initial_state(self) -> dict[str, torch.Tensor]:
        """Zeroed memory (as at a scene start), as torch tensors."""
        return {k: torch.from_numpy(v) for k, v in initial_state(self.specs["fusion_decoder"]).items()}


def build_model(variant: str | SpaRCConfig = "tiny", **overrides) -> SpaRC:
    """A SpaRC model (eval mode) from a preset name or a config, with optional field overrides."""
    cfg = variant if isinstance(variant, SpaRCConfig) else get_config(variant)
    if overrides:
        cfg = cfg.replace(**overrides)
    return SpaRC(cfg).eval()
