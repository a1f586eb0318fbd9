"""One SpaRC decoder layer in the paper's order (post-norm):

RAR (queries -> radar points) -> add&norm -> perspective aggregation (queries -> image features)
-> add&norm -> local self-attention (queries -> nearest queries and memory) -> add&norm -> FFN -> add&norm.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from sparc.config import SpaRCConfig
from sparc.modules.lsa import LocalSelfAttention
from sparc.modules.perspective import PerspectiveAggregation
from sparc.modules.rar import RadarKeys, RangeAdaptiveRadarAttention


@dataclass
class LayerTerms:
    """One layer's per-frame terms, computed for all layers at once (FusionDecoder): its radar keys and
    values (rar.radar_keys), the memory keys' projections (lsa.memory_keys) and the camera term of its
    perspective weights [N*P, L*G] (PerspectiveAggregation.camera_term)."""

    radar: RadarKeys
    mem_kv: tuple[torch.Tensor, torch.Tensor]
    cam_term: torch.Tensor


@dataclass
class FrameContext:
    """Per-frame tensors every decoder layer reads (computed once in FusionDecoder).

    radar [P, C] tokens, radar_pos [P, C], radar_xyz [P, 3] metres, radar_valid [P];
    table: feature_table of both fused levels; ego2img [N, 4, 4];
    mem_key, mem_key_pos [K, C]: memory entries that are keys only; nbr_idx, nbr_valid [Q, k] into
    (queries ++ memory keys); layers: each decoder layer's LayerTerms, in layer order."""

    radar: torch.Tensor
    radar_pos: torch.Tensor
    radar_xyz: torch.Tensor
    radar_valid: torch.Tensor
    table: torch.Tensor
    ego2img: torch.Tensor
    mem_key: torch.Tensor
    mem_key_pos: torch.Tensor
    nbr_idx: torch.Tensor
    nbr_valid: torch.Tensor
    layers: list[LayerTerms]


class DecoderLayer(nn.Module):
    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        c = cfg.embed_dims
        self.rar = RangeAdaptiveRadarAttention(cfg)
        self.perspective = PerspectiveAggregation(cfg)
        self.lsa = LocalSelfAttention(c, cfg.num_heads)
        f = cfg.ffn_dims
        self.ffn = nn.Sequential(nn.Linear(c, f), nn.ReLU(inplace=True), nn.Linear(f, c))
        self.norms = nn.ModuleList(nn.LayerNorm(c) for _ in range(4))

    def forward(
        self,
        query: torch.Tensor,
        query_pos: torch.Tensor,
        ref_xyz: torch.Tensor,
        ctx: FrameContext,
        terms: LayerTerms,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """query, query_pos [Q, C]; ref_xyz [Q, 3] metres (float32); terms: this layer's entry of
        ctx.layers. Returns the updated query [Q, C] and, per query, its sampling points that lost a
        visible view [Q] int64 (PerspectiveAggregation)."""
        # The residual stream is rank 3, (1, Q, C): the form of ORT's SkipLayerNormalization fusion
        x = self.norms[0](query[None] + self.rar.attend(query, query_pos, ref_xyz, terms.radar)[None])
        sampled, lost = self.perspective(x[0], query_pos, ref_xyz, ctx.table, ctx.ego2img, terms.cam_term)
        x = self.norms[1](x + sampled[None])  # (1, Q, C)
        lsa = self.lsa.attend(x[0], query_pos, terms.mem_kv, ctx.nbr_idx, ctx.nbr_valid)  # (Q, C)
        x = self.norms[2](x + lsa[None])  # (1, Q, C)
        return self.norms[3](x + self.ffn(x))[0], lost
