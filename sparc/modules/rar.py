"""Range-adaptive radar attention (paper, "Range Adaptive Radar Aggregation").

    Attn(q, k, v) = softmax(q k^T / sqrt(d) - alpha * ||p_q - p_k|| / r_max) v

Queries (object queries at their reference points) attend to every radar point; a learnable `alpha`
(init `cfg.rar_alpha_init`) penalises distance, `r_max = cfg.r_max`. Padded radar slots get zero weight
(and a frame without radar yields a zero update). Radar keys carry their Doppler velocity through a
motion-aware layer norm (`RadarTokens`), computed once per frame and shared by all layers.
Distances and the bias are float32.
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.config import SpaRCConfig
from sparc.modules.embeddings import MotionLayerNorm, nerf_encoding

# Logit given to padded keys before the softmax (finite, so a frame without radar stays NaN-free;
# safe in float16).
MASKED_LOGIT = -1.0e4


class RadarTokens(nn.Module):
    """Radar keys/values: MLN(Linear(radar_feats), c = NeRF code of (vx_comp, vy_comp)) -> [P, C]."""

    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        c = cfg.embed_dims
        self.proj = nn.Linear(cfg.radar.out_channels, c)
        self.mln = MotionLayerNorm(2 * 2 * 6, c)

    def forward(self, radar_feats: torch.Tensor, radar_points: torch.Tensor) -> torch.Tensor:
        x = self.proj(radar_feats.to(self.proj.weight.dtype))  # (P, C)
        doppler = nerf_encoding(radar_points[:, 4:6].float())  # (P, 24)
        return self.mln(x, doppler)


def range_bias(query_xyz: torch.Tensor, key_xyz: torch.Tensor, alpha: torch.Tensor, r_max: float):
    """-alpha * ||p_q - p_k|| / r_max, [Q, P] float32 (query_xyz [Q, 3], key_xyz [P, 3] metres)."""
    diff = query_xyz.float()[:, None, :] - key_xyz.float()[None, :, :]  # (Q, P, 3)
    dist = torch.sqrt((diff * diff).sum(-1))  # (Q, P)
    return -alpha.float() * dist / r_max


class RangeAdaptiveRadarAttention(nn.Module):
    """Multi-head attention of queries over radar points with the range bias (same bias in every head)."""

    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        c = cfg.embed_dims
        self.heads = cfg.rar_heads
        self.r_max = cfg.r_max
        self.alpha = nn.Parameter(torch.tensor(float(cfg.rar_alpha_init)))
        self.q_proj = nn.Linear(c, c)
        self.k_proj = nn.Linear(c, c)
        self.v_proj = nn.Linear(c, c)
        self.out_proj = nn.Linear(c, c)

    def attention_weights(self, query, query_pos, query_xyz, radar, radar_pos, radar_xyz, radar_valid):
        """Softmax weights [heads, Q, P]; padded points weigh 0 (all zero if no point is valid).

        query, query_pos [Q, C]; query_xyz [Q, 3] metres; radar, radar_pos [P, C]; radar_xyz [P, 3];
        radar_valid [P] bool."""
        q_len, c = query.shape
        dh = c // self.heads
        q = self.q_proj(query + query_pos).reshape(q_len, self.heads, dh).transpose(0, 1)  # (H, Q, dh)
        k = self.k_proj(radar + radar_pos).reshape(-1, self.heads, dh).permute(1, 2, 0)  # (H, dh, P)
        logits = torch.matmul(q, k).float() * (dh ** -0.5)  # (H, Q, P)
        logits = logits + range_bias(query_xyz, radar_xyz, self.alpha, self.r_max)[None]
        valid = radar_valid[None, None, :]  # (1, 1, P)
        logits = torch.where(valid, logits, torch.full_like(logits, MASKED_LOGIT))
        return torch.softmax(logits, dim=-1) * valid.float()  # (H, Q, P)

    def forward(self, query, query_pos, query_xyz, radar, radar_pos, radar_xyz, radar_valid):
        """Returns the attention output [Q, C] (before the residual)."""
        q_len, c = query.shape
        dh = c // self.heads
        w = self.attention_weights(query, query_pos, query_xyz, radar, radar_pos, radar_xyz, radar_valid)
        v = self.v_proj(radar).reshape(-1, self.heads, dh).transpose(0, 1)  # (H, P, dh)
        out = torch.matmul(w.to(v.dtype), v)  # (H, Q, dh)
        return self.out_proj(out.transpose(0, 1).reshape(q_len, c))  # (Q, C)
