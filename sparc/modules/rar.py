"""Range-adaptive radar attention (paper, "Range Adaptive Radar Aggregation").

    Attn(q, k, v) = softmax(q k^T / sqrt(d) - alpha * ||p_q - p_k|| / r_max) v

Queries (object queries at their reference points) attend to every radar point; a learnable `alpha`
(init `cfg.rar_alpha0`, r_max / 2 by default; one scalar as in the paper) penalises distance, `r_max = cfg.r_max`.
Training gives alpha its own optimizer group at a higher lr without weight decay
(sparc.train.config.TrainConfig.rar_alpha_lr_mult); the parameter, its name and this graph are as before. Padded
radar slots get zero weight (and a frame without radar yields a zero update). Radar keys carry their
Doppler velocity through a motion-aware layer norm (`RadarTokens`), computed once per frame and shared
by all layers. Each layer's projections of those tokens, their |k|^2 and the padding bias are per-frame
too (`radar_keys`, computed for all layers before the layer loop). Distances and the bias are float32.

With `cfg.rar_offsets` (not in the paper) each head also returns sum_k w_k (p_k - p_q) / OFFSET_SCALE, the
attention-weighted offset of the radar points from the query's reference point, projected into the
output by a zero-initialised Linear: the values say what the returns are, this says where they lie.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from sparc.config import SpaRCConfig
from sparc.modules.embeddings import MASKED_LOGIT, MotionLayerNorm, nerf_encoding

# Metres per unit of the offsets RAR returns with cfg.rar_offsets: a few metres, an object's half length,
# is what a query's refinement moves by.
OFFSET_SCALE = 4.0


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


class RadarKeys(NamedTuple):
    """One layer's per-frame radar terms (`radar_keys`): k, v [1, H, P, dh] (values of padded slots zeroed),
    xyz [P, 3] metres float32, k2 [P] = |xyz|^2, pad [P] (0 for valid slots, MASKED_LOGIT for padded) and
    valid [P] float32 (1 for valid slots, 0 for padded)."""

    k: torch.Tensor
    v: torch.Tensor
    xyz: torch.Tensor
    k2: torch.Tensor
    pad: torch.Tensor
    valid: torch.Tensor


def range_bias(query_xyz: torch.Tensor, key_xyz: torch.Tensor, alpha: torch.Tensor, r_max: float):
    """-alpha * ||p_q - p_k|| / r_max, [Q, P] float32 (query_xyz [Q, 3], key_xyz [P, 3] metres).

    Squared distances by |q|^2 + |k|^2 - 2 q.k (one [Q, P] matmul, no [Q, P, 3] tensor). Its float32
    cancellation error, measured against float64 with queries within ~0.5 m of radar points: at most
    2.6e-3 m over +-51.2 m and 2.9e-2 m over +-152.4 m, i.e. 1.3e-3 and 1.5e-2 logits at alpha = r_max / 2.
    Torch and ONNX Runtime round it alike (their biases within 1 ulp), so it costs no export parity;
    per-axis differences would be ~100x more exact at ~2x the bias's ONNX Runtime time.
    """
    k = key_xyz.float()
    return _range_bias(query_xyz, k, (k * k).sum(-1), alpha, r_max)


def _range_bias(query_xyz, key_xyz, key_sq, alpha, r_max: float) -> torch.Tensor:
    """range_bias with the keys' per-frame |k|^2 [P] given."""
    q = query_xyz.float()
    d2 = (q * q).sum(-1, keepdim=True) + key_sq[None, :] - 2.0 * (q @ key_xyz.T)  # (Q, P)
    return -alpha.float() * torch.sqrt(d2.clamp_min(1e-12)) / r_max


def _split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """[..., R, C] -> [..., H, R, C / H]."""
    *lead, r, c = x.shape
    return x.reshape(*lead, r, heads, c // heads).transpose(-3, -2)  # (..., H, R, dh)


def radar_keys(rars, radar, radar_pos, radar_xyz, radar_valid) -> list[RadarKeys]:
    """The per-frame radar terms of every layer's RAR (`rars`, in layer order): the keys of all layers in
    one GEMM over the stacked k_proj weights, the values in one over the stacked v_proj weights.

    radar, radar_pos [P, C]; radar_xyz [P, 3] metres; radar_valid [P] bool."""
    n, heads = len(rars), rars[0].heads
    p, c = radar.shape
    w_k = torch.cat([r.k_proj.weight for r in rars])  # (L*C, C)
    w_v = torch.cat([r.v_proj.weight for r in rars])  # (L*C, C)
    k = nn.functional.linear(radar + radar_pos, w_k, torch.cat([r.k_proj.bias for r in rars]))  # (P, L*C)
    v = nn.functional.linear(radar, w_v, torch.cat([r.v_proj.bias for r in rars]))  # (P, L*C)
    v = v * radar_valid[:, None].to(v.dtype)  # (P, L*C): padded values zeroed
    k = _split_heads(k.reshape(p, n, c).transpose(0, 1), heads)[:, None]  # (L, 1, H, P, dh)
    v = _split_heads(v.reshape(p, n, c).transpose(0, 1), heads)[:, None]  # (L, 1, H, P, dh)
    xyz = radar_xyz.float()
    k2 = (xyz * xyz).sum(-1)  # (P,)
    pad = torch.where(radar_valid, torch.zeros_like(k2), torch.full_like(k2, MASKED_LOGIT))  # (P,)
    valid = radar_valid.to(k2.dtype)  # (P,)
    return [RadarKeys(k[i], v[i], xyz, k2, pad, valid) for i in range(n)]


def weighted_offsets(w: torch.Tensor, query_xyz: torch.Tensor, keys: RadarKeys) -> torch.Tensor:
    """sum_k w_k (p_k - p_q) / OFFSET_SCALE over the valid radar points, [Q, H * 3] float32 (heads
    major); 0 for a frame without radar. w [1, H, Q, P] softmax weights; query_xyz [Q, 3] metres."""
    wv = w[0].float() * keys.valid  # (H, Q, P): padded slots weigh 0
    mean = torch.matmul(wv, keys.xyz)  # (H, Q, 3)
    offsets = mean - wv.sum(-1, keepdim=True) * query_xyz.float()[None]  # (H, Q, 3)
    return offsets.transpose(0, 1).reshape(query_xyz.shape[0], -1) / OFFSET_SCALE  # (Q, H * 3)


class RangeAdaptiveRadarAttention(nn.Module):
    """Multi-head attention of queries over radar points with the range bias (same bias in every head)."""

    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        c = cfg.embed_dims
        self.heads = cfg.rar_heads
        self.r_max = cfg.r_max
        self.alpha = nn.Parameter(torch.tensor(cfg.rar_alpha0))
        self.q_proj = nn.Linear(c, c)
        self.k_proj = nn.Linear(c, c)
        self.v_proj = nn.Linear(c, c)
        self.out_proj = nn.Linear(c, c)
        self.offset_proj = nn.Linear(3 * self.heads, c) if cfg.rar_offsets else None
        if self.offset_proj is not None:  # zero: a model with offsets starts as the one without
            nn.init.zeros_(self.offset_proj.weight)
            nn.init.zeros_(self.offset_proj.bias)

    def logits(self, query, query_pos, query_xyz, keys: RadarKeys) -> torch.Tensor:
        """Attention logits [1, H, Q, P] float32: q k^T / sqrt(dh) plus one additive bias [1, 1, Q, P]
        (the range bias; padded slots at about MASKED_LOGIT, whose softmax weight is 0 in float32).
        Rank-4 Q/K/V, MatMul + Add + Softmax + MatMul: the form ONNX Runtime's and OpenVINO's attention
        fusions match."""
        dh = query.shape[-1] // self.heads
        q = _split_heads(self.q_proj(query + query_pos) * (dh**-0.5), self.heads)[None]  # (1, H, Q, dh)
        bias = _range_bias(query_xyz, keys.xyz, keys.k2, self.alpha, self.r_max) + keys.pad  # (Q, P)
        return torch.matmul(q, keys.k.transpose(-1, -2)).float() + bias[None, None]  # (1, H, Q, P)

    def attend(self, query, query_pos, query_xyz, keys: RadarKeys) -> torch.Tensor:
        """The attention output [Q, C] (before the residual) on this layer's per-frame `keys`; padded
        points contribute exactly zero (their values are zeroed), so a frame without radar gives
        out_proj's bias (its offsets, with cfg.rar_offsets, are 0 too). A plain softmax: the sessions
        flush subnormal weights to zero."""
        q_len, c = query.shape
        w = torch.softmax(self.logits(query, query_pos, query_xyz, keys), dim=-1)  # (1, H, Q, P)
        out = torch.matmul(w.to(keys.v.dtype), keys.v)  # (1, H, Q, dh)
        out = self.out_proj(out.transpose(1, 2).reshape(q_len, c))  # (Q, C)
        if self.offset_proj is None:
            return out
        offsets = weighted_offsets(w, query_xyz, keys).to(out.dtype)  # (Q, H * 3)
        return out + self.offset_proj(offsets)

    def attention_weights(self, query, query_pos, query_xyz, radar, radar_pos, radar_xyz, radar_valid):
        """Softmax weights [heads, Q, P]; padded points weigh 0 (see `logits`).

        query, query_pos [Q, C]; query_xyz [Q, 3] metres; radar, radar_pos [P, C]; radar_xyz [P, 3];
        radar_valid [P] bool."""
        keys = radar_keys([self], radar, radar_pos, radar_xyz, radar_valid)[0]
        return torch.softmax(self.logits(query, query_pos, query_xyz, keys), dim=-1)[0]  # (H, Q, P)

    def forward(self, query, query_pos, query_xyz, radar, radar_pos, radar_xyz, radar_valid):
        """`attend` with this layer's radar terms computed here (the decoder computes them once per frame
        for all layers, `radar_keys`). Returns [Q, C]."""
        keys = radar_keys([self], radar, radar_pos, radar_xyz, radar_valid)[0]
        return self.attend(query, query_pos, query_xyz, keys)
