"""Positional encodings, the motion-aware layer norm and the masked softmax shared by the decoder.

Formulas follow StreamPETR (notes/model_facts.md, "Temporal memory"):
- `sine_embed_3d`: per axis p * 2*pi / 10000^(2*floor(i/2)/F), sin on even and cos on odd indices,
  axes concatenated as (y, x, z).
- `sine_embed_1d`: the same for one value (the memory age).
- `nerf_encoding`: sin and cos of x * 2^f for f = 0..5 (the MLN condition).
- `MotionLayerNorm` (MLN): gamma(c) * LN(x) + beta(c), LN without affine, gamma/beta start at 1/0.
- `masked_softmax`: softmax where masked entries weigh exactly 0.
All encodings are computed in float32 (geometry), whatever the feature precision.
"""

from __future__ import annotations

import math

import torch
from torch import nn

SINE_TEMPERATURE = 10000.0
NERF_FREQUENCIES = 6
# Logit given to masked entries (finite: an all-masked row stays NaN-free; representable in float16).
MASKED_LOGIT = -1.0e4


def masked_softmax(logits: torch.Tensor, valid: torch.Tensor, dim: int) -> torch.Tensor:
    """Softmax over `dim` where entries with valid == False weigh exactly 0 (an all-masked row is 0).

    No floor under the logits: weights far below a row's maximum are subnormal, which the inference
    sessions flush to zero (runtime ort_sessions.DENORMAL_AS_ZERO, OpenVINO's denormals optimisation)."""
    x = torch.where(valid, logits.float(), torch.full_like(logits.float(), MASKED_LOGIT))
    return torch.softmax(x, dim) * valid.float()


def _sine(x: torch.Tensor, num_feats: int, temperature: float) -> torch.Tensor:
    """x [...] -> [..., num_feats]: sin(x*2pi/t_i) at even i, cos at odd i, t_i = T^(2*(i//2)/F).

    The cosines are sin(. + pi/2), so the graph holds one Sin and no slices or interleaving stack."""
    i = torch.arange(num_feats, dtype=torch.float32, device=x.device)
    dim_t = temperature ** (2.0 * torch.div(i, 2, rounding_mode="floor") / num_feats)  # (F,)
    phase = torch.remainder(i, 2) * (math.pi / 2)  # (F,): 0 at even i, pi/2 at odd i
    return torch.sin(x.float()[..., None] * (2.0 * math.pi) / dim_t + phase)  # (..., F)


def sine_embed_3d(pos: torch.Tensor, num_feats: int = 128, temperature: float = SINE_TEMPERATURE):
    """pos [..., 3] normalised (x, y, z) -> [..., 3 * num_feats], axes in (y, x, z) order."""
    yxz = pos[..., [1, 0, 2]]  # (..., 3)
    return _sine(yxz, num_feats, temperature).flatten(-2)  # (..., 3, F) -> (..., 3F)


def sine_embed_1d(x: torch.Tensor, num_feats: int = 256, temperature: float = SINE_TEMPERATURE):
    """x [..., 1] -> [..., num_feats]."""
    return _sine(x[..., 0], num_feats, temperature)


def nerf_encoding(x: torch.Tensor, num_freqs: int = NERF_FREQUENCIES) -> torch.Tensor:
    """x [..., D] -> [..., D * 2 * num_freqs], ordered (freq, sin/cos, d) as NeRF's loop concatenates."""
    freqs = 2.0 ** torch.arange(num_freqs, dtype=torch.float32, device=x.device)  # (F,)
    arg = x.float()[..., None, :] * freqs[:, None]  # (..., F, D)
    enc = torch.stack([torch.sin(arg), torch.cos(arg)], dim=-2)  # (..., F, 2, D)
    return enc.flatten(-3)  # (..., F*2*D)


def mlp2(in_dims: int, hidden: int, out_dims: int) -> nn.Sequential:
    """Linear -> ReLU -> Linear (query position embedding, camera embedding)."""
    return nn.Sequential(nn.Linear(in_dims, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out_dims))


class MotionLayerNorm(nn.Module):
    """StreamPETR's MLN: out = gamma(c) * LN(x) + beta(c); at init it is a plain LayerNorm.

    `condition(c)` and `modulate(x, gamma, beta)` are split so that a condition computed once per frame
    can modulate features in every decoder layer.
    """

    def __init__(self, c_dims: int, dims: int):
        super().__init__()
        self.reduce = nn.Sequential(nn.Linear(c_dims, dims), nn.ReLU())
        self.gamma = nn.Linear(dims, dims)
        self.beta = nn.Linear(dims, dims)
        self.norm = nn.LayerNorm(dims, elementwise_affine=False)
        nn.init.zeros_(self.gamma.weight)
        nn.init.ones_(self.gamma.bias)
        nn.init.zeros_(self.beta.weight)
        nn.init.zeros_(self.beta.bias)

    def condition(self, c: torch.Tensor):
        """c [..., c_dims] -> (gamma, beta), each [..., dims]."""
        h = self.reduce(c.to(self.gamma.weight.dtype))
        return self.gamma(h), self.beta(h)

    def modulate(self, x: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
        return gamma * self.norm(x) + beta

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        gamma, beta = self.condition(c)
        return self.modulate(x, gamma, beta)


class QueryPositionEmbedding(nn.Module):
    """Learned positional embedding of normalised 3D points: MLP(3F -> C -> C) of `sine_embed_3d`.

    Shared by object queries, memory entries and radar points, so all live in one embedding space
    (paper: radar points "are encoded in the same positional embedding space as the object queries").
    """

    def __init__(self, dims: int):
        super().__init__()
        self.num_feats = dims // 2
        self.mlp = mlp2(3 * self.num_feats, dims, dims)

    def forward(self, pos_norm: torch.Tensor) -> torch.Tensor:
        """pos_norm [..., 3] in [0, 1] over the point-cloud range -> [..., C]."""
        emb = sine_embed_3d(pos_norm, self.num_feats)
        return self.mlp(emb.to(self.mlp[0].weight.dtype))
