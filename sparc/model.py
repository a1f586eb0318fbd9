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
from sparc.spec import fusion_decoder_spec, initial_state


class SpaRC(nn.Module):
    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        self.cfg = cfg
        self.camera = CameraBackbone(cfg)
        self.radar = RadarEncoder(cfg)
        self.decoder = FusionDecoder(cfg)
        spec = fusion_decoder_spec(cfg)
        self.decoder_inputs = spec.input_names
        self.decoder_outputs = spec.output_names

    def forward(self, frame: dict[str, torch.Tensor], state: dict[str, torch.Tensor]):
        """frame: images, radar_points, radar_valid, ego2img, ego_delta, dt, prev_exists (spec names);
        state: the memory tensors. Returns (detections: scores/labels/boxes/box_valid, new state)."""
        feats = dict(zip(("img_feats_s16", "img_feats_s32"), self.camera(frame["images"])))
        feats["radar_feats"] = self.radar(frame["radar_points"], frame["radar_valid"])
        named = {**frame, **state, **feats}
        outs = dict(zip(self.decoder_outputs, self.decoder(*(named[n] for n in self.decoder_inputs))))
        new_state = {n[len("new_"):]: outs.pop(n) for n in list(outs) if n.startswith("new_")}
        return outs, new_state

    def initial_state(self) -> dict[str, torch.Tensor]:
        """Zeroed memory (as at a scene start), as torch tensors."""
        return {k: torch.from_numpy(v) for k, v in initial_state(fusion_decoder_spec(self.cfg)).items()}


def build_model(variant: str | SpaRCConfig = "tiny", **overrides) -> SpaRC:
    """A SpaRC model (eval mode) from a preset name or a config, with optional field overrides."""
    cfg = variant if isinstance(variant, SpaRCConfig) else get_config(variant)
    if overrides:
        cfg = cfg.replace(**overrides)
    return SpaRC(cfg).eval()
