"""Tiny's radar encoder: no serialization, one hierarchical aggregation of direct neighbours (FRNet-like).

Paper (Inference Optimization): "The Tiny configuration drops the point serialization for a single
hierarchical downsampling aggregation of direct neighboring points". Here:
1. per-point MLP embedding (Linear + LN + GELU, `embed_depth` layers, `neighbour_channels` wide);
2. fine level: every point max-aggregates its `neighbour_k` nearest valid points (`NeighbourConv`,
   residual);
3. coarse level: centres = every `CENTRE_STRIDE`-th valid point along the z-order curve (a spatially
   spread, permutation-invariant subset with a static count of ceil(P / stride) slots); each centre
   max-aggregates the fine features of its `neighbour_k` nearest points (its row of the fine kNN, so
   a two-hop receptive field without a second P x P search), and every point gathers the features of
   its nearest centre back;
4. output: Linear(fine ++ gathered coarse) + LN.
Cost: two kNN searches (P x P and P x P/4) and O(P k C) aggregation; shapes are static.
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.config import RadarEncoderConfig
from sparc.modules.ptv3 import NeighbourConv, point_stem
from sparc.ops import gather_rows, knn

CENTRE_STRIDE = 4  # one coarse centre per 4 valid points along the z-order (not in the paper)


def coarse_centres(perm: torch.Tensor, valid: torch.Tensor):
    """Every CENTRE_STRIDE-th valid point along the z-order (perm [P] int32, valid points first; from
    the radar preprocessing): slots [M] int32 and valid [M] bool."""
    picks = torch.arange(0, perm.shape[0], CENTRE_STRIDE, dtype=torch.int64, device=perm.device)  # (M,)
    slots = gather_rows(perm, picks)  # (M,)
    return slots, gather_rows(valid, slots)


class NeighbourEncoder(nn.Module):
    """Tiny's radar encoder: features [P, 7] -> [P, neighbour_channels]."""

    def __init__(self, r: RadarEncoderConfig):
        super().__init__()
        c = r.neighbour_channels
        self.k = r.neighbour_k
        self.embed = point_stem(r.in_channels, c, r.embed_depth)
        self.fine = NeighbourConv(c, c)
        self.coarse = NeighbourConv(c, c)
        self.fuse = nn.Linear(2 * c, c)
        self.norm = nn.LayerNorm(c)

    def forward(
        self, feats: torch.Tensor, xyz: torch.Tensor, valid: torch.Tensor, perm: torch.Tensor
    ) -> torch.Tensor:
        """feats [P, 7], xyz [P, 3] metres, valid [P], perm [1, 1, P] int32 (z-order, radar_perm)."""
        k = min(self.k, xyz.shape[0])
        x = self.embed(feats)  # (P, C)
        idx, nbr_valid = knn(xyz, xyz, valid, k)  # (P, k)
        x = x + self.fine(x, xyz, xyz, idx, nbr_valid)
        slots, centre_valid = coarse_centres(perm[0, 0], valid)  # (M,)
        centre_xyz = gather_rows(xyz, slots)  # (M, 3)
        centre_nbrs = gather_rows(idx, slots), gather_rows(nbr_valid, slots)  # (M, k) each
        centre = self.coarse(x, xyz, centre_xyz, *centre_nbrs)  # (M, C)
        nearest, _ = knn(xyz, centre_xyz, centre_valid, 1)  # (P, 1)
        up = gather_rows(centre, nearest[:, 0])  # (P, C)
        return self.norm(self.fuse(torch.cat([x, up], dim=1)))  # (P, 2C) -> (P, C)
