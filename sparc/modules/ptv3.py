"""Reduced Point Transformer V3 (paper table "Radar Backbone Settings"), static-shaped for export.

Every level of the U-Net keeps all P slots; a validity mask says which slots hold a point of that level.
- Block: x += CPE(x); x += PatchAttention(LN(x)); x += MLP(LN(x)) (pre-norm, MLP ratio 4, GELU,
  drop path in training only). Block i of the network (counted over encoder then decoder blocks) uses
  serialization order i % len(orders); in training the orders are shuffled per level.
- CPE (PTv3's xCPE is a 3x3x3 submanifold sparse conv + Linear + LN). Here: a kNN point conv,
  max_j (W_f x_j + W_p (p_j - p_i)) over the k nearest valid points of the level, then Linear + LN.
  Chosen over an exact 27-offset grid gather because at the 0.05 m grid radar points (metres apart)
  almost never share a 3x3x3 neighbourhood, so that conv would see only the point itself; kNN always
  finds local context, costs O(P k C) instead of O(27 P C^2), and runs through the `sparc.ops.knn`
  custom op (ONNX has no searchsorted for the hash lookup).
- Grid pooling (stride 2): parent cell = grid // 2; the first point of each parent cell along the
  z-order is the cell's representative (valid at the coarser level); features Linear then max-reduced
  into it, coordinates averaged. Unpooling gathers each point's representative's coarse features.
- The integer work (serialization codes, orders, cells) is not in here: the graph takes, per level, the
  int32 permutations of every order and the representative of every slot (`radar_perm`,
  `radar_inverse`, `radar_pool` in sparc.spec; sparc.runtime.preprocess.radar_order makes them) and
  only gathers/scatters with them.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from sparc.config import ConfigError, RadarEncoderConfig
from sparc.ops import gather_rows, knn

REL_POS_SCALE_M = 4.0  # metres; relative neighbour offsets are divided by this (typical radar spacing)


def point_stem(in_channels: int, channels: int, depth: int) -> nn.Sequential:
    """Per-point embedding: `depth` x (Linear + LayerNorm + GELU)."""
    layers: list[nn.Module] = []
    for i in range(depth):
        layers += [
            nn.Linear(in_channels if i == 0 else channels, channels),
            nn.LayerNorm(channels),
            nn.GELU(),
        ]
    return nn.Sequential(*layers)


class DropPath(nn.Module):
    """Stochastic depth per point (PTv3 drops residual branches row-wise); identity outside training."""

    def __init__(self, p: float):
        super().__init__()
        self.p = float(p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        keep = (torch.rand(x.shape[0], 1, device=x.device) >= self.p).to(x.dtype)  # (P, 1)
        return x * keep / (1.0 - self.p)


class PointLevel:
    """The points of one U-Net level: coordinates, validity, the orders' permutations, cached neighbours."""

    def __init__(
        self,
        xyz: torch.Tensor,
        valid: torch.Tensor,
        perm: torch.Tensor,
        inverse: torch.Tensor,
        order_ids: list[int],
        k: int,
    ):
        self.xyz = xyz  # (P, 3) metres (cell means at coarse levels)
        self.valid = valid  # (P,) bool
        self.perm = perm  # (O, P) int32: sorted position -> slot, per serialization order
        self.inverse = inverse  # (O, P) int32: slot -> sorted position
        self.order_ids = order_ids  # block i uses order order_ids[i % O] (shuffled in training)
        self.k = min(k, xyz.shape[0])
        self._nbrs: tuple[torch.Tensor, torch.Tensor] | None = None

    def order(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(perm, inverse) [P] of serialization order `index % O`."""
        o = self.order_ids[index % len(self.order_ids)]
        return self.perm[o], self.inverse[o]

    def neighbours(self) -> tuple[torch.Tensor, torch.Tensor]:
        """k nearest valid points of every slot: idx [P, k] int64, nbr_valid [P, k] bool (cached)."""
        if self._nbrs is None:
            self._nbrs = knn(self.xyz, self.xyz, self.valid, self.k)
        return self._nbrs


class NeighbourConv(nn.Module):
    """Point conv over given neighbours: max_j (W_f x_j + W_p (p_j - p_i) / scale), then Linear + LN.

    W_p (p_j - p_i) = W_p p_j - W_p p_i and the second term does not depend on j, so it is taken out
    of the max: only per-key rows g = W_f x + W_p p / scale are gathered (no [Q, k, 3] -> [Q, k, C] map).
    Invalid neighbour slots are pointed at the nearest neighbour (a duplicate leaves the max unchanged),
    so no [Q, k, C] mask is built. Queries may differ from keys (Tiny's coarse level); queries without
    a valid neighbour get the (finite) output of a zero vector.
    """

    def __init__(self, in_channels: int, channels: int):
        super().__init__()
        self.feat = nn.Linear(in_channels, channels)
        self.pos = nn.Linear(3, channels, bias=False)
        self.out = nn.Linear(channels, channels)
        self.norm = nn.LayerNorm(channels)

    def forward(
        self,
        x: torch.Tensor,
        key_xyz: torch.Tensor,
        query_xyz: torch.Tensor,
        idx: torch.Tensor,
        nbr_valid: torch.Tensor,
    ) -> torch.Tensor:
        g = self.feat(x) + self.pos(key_xyz / REL_POS_SCALE_M)  # (K, C)
        idx = torch.where(nbr_valid, idx, idx[:, :1])  # (Q, k) invalid slots -> nearest neighbour
        h = gather_rows(g, idx).amax(dim=1) - self.pos(query_xyz / REL_POS_SCALE_M)  # (Q, k, C) -> (Q, C)
        h = torch.where(nbr_valid[:, :1], h, torch.zeros_like(h))  # nearest invalid: no valid neighbour
        return self.norm(self.out(h))


class PatchAttention(nn.Module):
    """Multi-head self-attention inside patches of `patch_size` consecutive points along an order."""

    def __init__(self, channels: int, heads: int, patch_size: int, qkv_bias: bool):
        super().__init__()
        if channels % heads != 0:
            raise ConfigError(
                f"radar attention: {channels} channels do not split into {heads} heads; "
                "change radar.enc_heads/dec_heads or the channels"
            )
        self.heads = heads
        self.patch = patch_size
        self.scale = (channels // heads) ** -0.5
        self.qkv = nn.Linear(channels, 3 * channels, bias=qkv_bias)
        self.proj = nn.Linear(channels, channels)

    def forward(
        self, x: torch.Tensor, perm: torch.Tensor, inverse: torch.Tensor, valid: torch.Tensor
    ) -> torch.Tensor:
        p, c = x.shape
        k = self.patch
        n = math.ceil(p / k)  # patches; the tail is padded with invalid slots
        pad = torch.zeros(n * k - p, dtype=perm.dtype, device=perm.device)
        idx = torch.cat([perm, pad])  # (n*k,) slots in order
        key_valid = torch.cat([gather_rows(valid, perm), pad.to(torch.bool)]).reshape(
            n, 1, 1, k
        )  # (n, 1, 1, k)
        qkv = self.qkv(gather_rows(x, idx))  # (n*k, 3C)
        q, kk, v = (
            qkv.reshape(n, k, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4).unbind(0)
        )  # (n, H, k, D)
        attn = (q * self.scale) @ kk.transpose(-2, -1)  # (n, H, k, k)
        attn = attn.masked_fill(~key_valid, torch.finfo(attn.dtype).min).softmax(dim=-1)
        out = (attn @ v).transpose(1, 2).reshape(n * k, c)  # (n, H, k, D) -> (n, k, H, D) -> (n*k, C)
        return gather_rows(self.proj(out), inverse)  # (P, C) back in slot order


class Block(nn.Module):
    """PTv3 block: CPE, pre-norm patch attention and pre-norm MLP, each with a residual."""

    def __init__(
        self,
        channels: int,
        heads: int,
        patch_size: int,
        r: RadarEncoderConfig,
        drop_path: float,
        order_index: int,
    ):
        super().__init__()
        self.order_index = order_index
        self.cpe = NeighbourConv(channels, channels)
        self.norm1 = nn.LayerNorm(channels)
        self.attn = PatchAttention(channels, heads, patch_size, r.qkv_bias)
        self.norm2 = nn.LayerNorm(channels)
        hidden = int(channels * r.mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(channels, hidden), nn.GELU(), nn.Linear(hidden, channels))
        self.drop_path = DropPath(drop_path)

    def forward(self, x: torch.Tensor, level: PointLevel) -> torch.Tensor:
        x = x + self.cpe(x, level.xyz, level.xyz, *level.neighbours())
        perm, inverse = level.order(self.order_index)
        x = x + self.drop_path(self.attn(self.norm1(x), perm, inverse, level.valid))
        return x + self.drop_path(self.mlp(self.norm2(x)))


class GridPooling(nn.Module):
    """Stride-2 grid pooling into representative slots: Linear, max over the cell, LN + GELU."""

    def __init__(self, in_channels: int, channels: int):
        super().__init__()
        self.proj = nn.Linear(in_channels, channels)
        self.norm = nn.LayerNorm(channels)
        self.act = nn.GELU()

    def forward(self, x: torch.Tensor, level: PointLevel, rep: torch.Tensor):
        """rep [P] int32: representative slot of each slot (radar_pool). Returns (coarse features [P, C],
        coarse xyz [P, 3] (cell means at representative slots), coarse_valid [P])."""
        slot = torch.arange(rep.shape[0], dtype=rep.dtype, device=rep.device)
        coarse_valid = level.valid & (rep == slot)  # (P,) representatives of valid points
        rep = rep.to(torch.int64)  # scatter indices (values < P)
        f = self.proj(x)  # (P, C)
        init = torch.full_like(f, torch.finfo(f.dtype).min)
        f = init.scatter_reduce(0, rep[:, None].expand_as(f), f, "amax")  # (P, C) max into representatives
        f = self.act(self.norm(torch.where(coarse_valid[:, None], f, torch.zeros_like(f))))
        w = level.valid.to(level.xyz.dtype)[:, None]  # (P, 1)
        sums = torch.zeros_like(level.xyz).scatter_add(0, rep[:, None].expand_as(level.xyz), level.xyz * w)
        count = torch.zeros_like(w).scatter_add(0, rep[:, None], w)  # (P, 1)
        xyz = sums / count.clamp_min(1.0)  # (P, 3) cell means at representative slots
        return f, xyz, coarse_valid


class GridUnpooling(nn.Module):
    """Back to the finer level: proj_skip(skip) + proj(coarse)[representative] (Linear + LN + GELU each)."""

    def __init__(self, coarse_channels: int, skip_channels: int, channels: int):
        super().__init__()
        self.proj = point_stem(coarse_channels, channels, 1)
        self.proj_skip = point_stem(skip_channels, channels, 1)

    def forward(self, coarse: torch.Tensor, skip: torch.Tensor, rep: torch.Tensor) -> torch.Tensor:
        return self.proj_skip(skip) + gather_rows(self.proj(coarse), rep)  # (P, C)


def _blocks(
    r: RadarEncoderConfig, channels: int, heads: int, patch: int, drop: list[float], first_index: int
) -> nn.ModuleList:
    return nn.ModuleList(Block(channels, heads, patch, r, d, first_index + i) for i, d in enumerate(drop))


class PTv3UNet(nn.Module):
    """The reduced PTv3 U-Net over static point slots: features [P, 7] -> [P, out_channels]."""

    def __init__(self, r: RadarEncoderConfig):
        super().__init__()
        s = r.num_stages
        self.r = r
        enc, dec = r.enc_channels, r.dec_channels
        self.embed = point_stem(r.in_channels, r.embed_channels, r.embed_depth)
        self.embed_proj = nn.Linear(r.embed_channels, enc[0]) if r.embed_channels != enc[0] else nn.Identity()
        enc_drop = torch.linspace(0.0, r.drop_path, sum(r.enc_depths[:s])).tolist()
        dec_drop = torch.linspace(0.0, r.drop_path, sum(r.dec_depths[: s - 1])).tolist()[::-1]
        self.pools = nn.ModuleList(GridPooling(enc[i - 1], enc[i]) for i in range(1, s))
        self.encoder, self.unpools, self.decoder = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        n = 0
        for i in range(s):
            d = r.enc_depths[i]
            self.encoder.append(
                _blocks(r, enc[i], r.enc_heads[i], r.enc_patch_size[i], enc_drop[n : n + d], n)
            )
            n += d
        m = 0
        for i in range(s - 2, -1, -1):  # decoder stages, coarse to fine
            d = r.dec_depths[i]
            self.unpools.append(GridUnpooling(enc[s - 1] if i == s - 2 else dec[i + 1], enc[i], dec[i]))
            self.decoder.append(
                _blocks(r, dec[i], r.dec_heads[i], r.dec_patch_size[i], dec_drop[m : m + d], n)
            )
            n, m = n + d, m + d

    def _order_ids(self) -> list[int]:
        ids = list(range(len(self.r.orders)))
        if self.training and self.r.shuffle_orders:
            ids = torch.randperm(len(ids)).tolist()
        return ids

    def forward(
        self,
        feats: torch.Tensor,
        xyz: torch.Tensor,
        valid: torch.Tensor,
        perm: torch.Tensor,
        inverse: torch.Tensor,
        pool: torch.Tensor | None,
    ) -> torch.Tensor:
        """feats [P, 7] normalised, xyz [P, 3] metres, valid [P]; perm/inverse [L, O, P] int32 and pool
        [L-1, P] int32 (sparc.spec.radar_index_specs)."""
        level = PointLevel(xyz, valid, perm[0], inverse[0], self._order_ids(), self.r.cpe_neighbours)
        x = self.embed_proj(self.embed(feats))  # (P, enc_channels[0])
        x, skips = self._encode(x, level, perm, inverse, pool)
        return self._decode(x, skips)

    def _encode(self, x: torch.Tensor, level: PointLevel, perm, inverse, pool):
        """Encoder stages; returns the deepest features and (features, level, rep) of every finer stage."""
        skips = []
        for i, blocks in enumerate(self.encoder):
            if i > 0:
                rep = pool[i - 1]  # (P,) int32
                pooled, xyz, valid = self.pools[i - 1](x, level, rep)
                skips.append((x, level, rep))
                x = pooled
                level = PointLevel(xyz, valid, perm[i], inverse[i], self._order_ids(), self.r.cpe_neighbours)
            for blk in blocks:
                x = blk(x, level)
        return x, skips

    def _decode(self, x: torch.Tensor, skips: list) -> torch.Tensor:
        """Decoder stages, coarse to fine: unpool onto the finer level's points, then its blocks."""
        for unpool, blocks in zip(self.unpools, self.decoder):
            skip, level, rep = skips.pop()
            x = unpool(x, skip, rep)
            for blk in blocks:
                x = blk(x, level)
        return x
