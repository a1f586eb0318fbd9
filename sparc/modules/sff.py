"""Sparse Frustum Fusion (paper, "Sparse Frustum Fusion"): radar points attended to by image columns.

Radar points are projected into every view. For each FPN level and image column, `sparc.ops.column_topk`
picks the K points whose horizontal pixel position is nearest the column centre; every pixel of the
column cross-attends to those K keys (radar features + a learned embedding of depth and horizontal
offset), and the result is added to the image features. Cost per level: an [N, W, P] distance table
for the selection and O(N * W * H * K * C) for the attention; no [N, W, H, P] tensor is built.

Per-level modules: the two levels have their own parameters (`SFFLevel` each). FPN levels carry
features of different receptive fields and a column of the stride-32 map spans twice the image width of
a stride-16 column, so the association a level learns (how far a point may be from its column, how depth
maps to rows) differs; the extra cost is ~2 C^2 + 2 C_r C parameters per level and no extra compute.
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.config import SpaRCConfig
from sparc.errors import ModelError
from sparc.modules.projection import project_points
from sparc.ops import column_topk, gather_rows


class SFFShapeError(ModelError, ValueError):
    """An SFF input does not have the shape the config implies; the message names the tensor."""


def column_centres(width: int, stride: int, device: torch.device | None = None) -> torch.Tensor:
    """Centre of each feature column in network-input pixels: (c + 0.5) * stride, [width] float32."""
    return (torch.arange(width, dtype=torch.float32, device=device) + 0.5) * stride


def usable_points(u: torch.Tensor, in_front: torch.Tensor, valid: torch.Tensor, image_width: int):
    """Points SFF may select in a view: real, in front of the camera, 0 <= u < image_width. [N, P] bool."""
    inside = (u >= 0.0) & (u < float(image_width))  # (N, P)
    return valid[None, :] & in_front & inside


def column_neighbours(u: torch.Tensor, usable: torch.Tensor, width: int, stride: int, k: int):
    """The k usable points nearest each column of a level: idx [N, W, k] into P, sel_valid [N, W, k]."""
    centres = column_centres(width, stride, u.device)  # (W,)
    # Unusable points get a finite u so the distance stays finite; column_topk masks them anyway.
    u_safe = torch.where(usable, u, 0.0)  # (N, P)
    return column_topk(u_safe, usable, centres, k)


# Hidden width of the positional MLPs: their inputs are two scalars, so a narrow layer suffices and
# keeps the per-key cost (N * W * K rows) small.
POS_HIDDEN = 64


def _pos_mlp(dims: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(2, POS_HIDDEN), nn.ReLU(inplace=True), nn.Linear(POS_HIDDEN, dims))


class SFFLevel(nn.Module):
    """Column cross-attention of one FPN level (pixels of a column -> its K radar keys).

    Keys and values are linear maps of (radar feature projected to C + learned embedding of depth and
    horizontal offset); both maps are folded into the two parts, so the radar part is computed once
    per point ([P, 2C], then gathered) and the embedding directly yields key and value terms.
    """

    def __init__(self, cfg: SpaRCConfig, stride: int, feature_size: tuple[int, int]):
        super().__init__()
        c = cfg.embed_dims
        self.stride = stride
        self.k = cfg.sff_k
        self.heads = cfg.sff_heads
        self.image_size = tuple(cfg.image_size)
        self.depth_max = float(cfg.sff_depth_max)
        self.radar_kv = nn.Linear(cfg.radar.out_channels, 2 * c)  # per point: key and value parts
        self.key_pos = _pos_mlp(2 * c)  # (depth / depth_max, (u - centre) / image width) -> key, value
        self.query_pos = _pos_mlp(c)  # (x / image width, y / image height) of the pixel centre
        self.query_norm = nn.LayerNorm(c)
        self.q_proj = nn.Linear(c, c)
        self.out_proj = nn.Linear(c, c)
        self.register_buffer("pixel_xy", self._pixel_xy(feature_size), persistent=False)

    def _pixel_xy(self, feature_size: tuple[int, int]) -> torch.Tensor:
        """Normalised centres of the level's pixels, [W, H, 2] as (x, y) in [0, 1]."""
        h, w = feature_size
        hin, win = self.image_size
        x = column_centres(w, self.stride) / win  # (W,)
        y = column_centres(h, self.stride) / hin  # (H,)
        return torch.stack(torch.meshgrid(x, y, indexing="ij"), dim=-1)  # (W, H, 2)

    def forward(self, feat, radar_feats, geo, u, usable):
        """feat [N, C, H, W]; radar_feats [P, Cr] (zero at invalid points); geo [N*P, 2] (depth, u) per
        view and point; u, usable [N, P]. Returns the fused maps feat + fusion term column-major,
        [N, W, H, C] (the term is zero in a view without usable points)."""
        w = feat.shape[3]
        idx, sel_valid = column_neighbours(u, usable, w, self.stride, self.k)  # (N, W, K) each
        keys, values = self._keys(radar_feats.to(feat.dtype), geo, idx, sel_valid)  # (N, W, K, C) each
        columns = feat.permute(0, 3, 2, 1)  # (N, W, H, C)
        queries = self.q_proj(
            self.query_norm(columns) + self.query_pos(self.pixel_xy.to(feat.dtype))
        )  # (N, W, H, C)
        out = self._attend(queries, keys, values, sel_valid)  # (N, W, H, C)
        col_has_key = sel_valid[..., :1].to(out.dtype)  # (N, W, 1): nearest slot valid <=> any valid
        return columns + self.out_proj(out) * col_has_key[..., None]  # (N, W, H, C)

    def _keys(self, radar_feats, geo, idx, sel_valid):
        """Keys and values of the selected points, [N, W, K, C] each."""
        n, w, k = idx.shape
        p = radar_feats.shape[0]
        view_offset = torch.arange(n, device=idx.device)[:, None, None] * p  # (N, 1, 1)
        sel_geo = gather_rows(geo, idx + view_offset)  # (N, W, K, 2): depth, u
        centres = column_centres(w, self.stride, idx.device)[None, :, None]  # (1, W, 1)
        depth_n = sel_geo[..., 0] / self.depth_max  # (N, W, K)
        offset_n = (sel_geo[..., 1] - centres) / float(self.image_size[1])  # (N, W, K)
        pos_in = torch.stack([depth_n, offset_n], dim=-1)  # (N, W, K, 2)
        # Unselected slots may hold any geometry (behind the camera: huge u); zero it before the MLP.
        pos_in = torch.where(sel_valid[..., None], pos_in, 0.0).to(radar_feats.dtype)  # (N, W, K, 2)
        kv = gather_rows(self.radar_kv(radar_feats), idx) + self.key_pos(pos_in)  # (N, W, K, 2C)
        return kv.chunk(2, dim=-1)  # (N, W, K, C) each

    def _attend(self, q, keys, values, sel_valid):
        """Multi-head attention of each column's H pixels (projected queries) over its K keys.

        A masked score is the dtype's lowest value, so exp(score - max) underflows to exactly 0 when the
        column has a valid key; a column without one is zeroed after the output projection."""
        n, w, h, c = q.shape
        k, nh = keys.shape[2], self.heads
        dh = c // nh
        q = q.reshape(n, w, h, nh, dh).permute(0, 1, 3, 2, 4)  # (N, W, nh, H, dh)
        kk = keys.reshape(n, w, k, nh, dh).permute(0, 1, 3, 4, 2)  # (N, W, nh, dh, K)
        v = values.reshape(n, w, k, nh, dh).permute(0, 1, 3, 2, 4)  # (N, W, nh, K, dh)
        scores = torch.matmul(q, kk) * (dh**-0.5)  # (N, W, nh, H, K)
        key_mask = sel_valid[:, :, None, None, :]  # (N, W, 1, 1, K)
        scores = torch.where(key_mask, scores, torch.finfo(scores.dtype).min)
        weights = torch.softmax(scores, dim=-1)  # (N, W, nh, H, K); exactly 0 on masked keys
        out = torch.matmul(weights, v)  # (N, W, nh, H, dh)
        return out.permute(0, 1, 3, 2, 4).reshape(n, w, h, c)  # (N, W, H, C)


class SparseFrustumFusion(nn.Module):
    """Fuses radar point features into both FPN levels; returns each level's feats + fusion
    column-major, [N, W, H, C]: the layout SFF attends in and perspective aggregation's feature table
    reads (a reshape, no transpose back to [N, C, H, W])."""

    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        self.cfg = cfg
        self.levels = nn.ModuleList(
            SFFLevel(cfg, s, size) for s, size in zip(cfg.fpn_strides, cfg.feature_sizes())
        )

    def forward(self, feats, radar_feats, radar_points, radar_valid, ego2img) -> list[torch.Tensor]:
        """feats [img_feats_s16 [N, C, H16, W16], img_feats_s32 [N, C, H32, W32]], radar_feats [P, Cr],
        radar_points [P, 7] (reference frame), radar_valid [P] bool, ego2img [N, 4, 4]."""
        self._check_shapes(feats, radar_feats, radar_points, radar_valid, ego2img)
        uv, depth, in_front = project_points(radar_points[:, :3], ego2img, self.cfg.image_size)
        u = uv[..., 0]  # (N, P)
        usable = usable_points(u, in_front, radar_valid, self.cfg.image_size[1])  # (N, P)
        geo = torch.stack([depth, u], dim=-1).reshape(-1, 2)  # (N*P, 2): float32 geometry
        # Padded slots may hold anything; zero them so a masked key never multiplies a NaN or inf.
        radar_feats = torch.where(radar_valid[:, None], radar_feats, 0.0)  # (P, Cr)
        return [level(feat, radar_feats, geo, u, usable) for feat, level in zip(feats, self.levels)]

    def _check_shapes(self, feats, radar_feats, radar_points, radar_valid, ego2img) -> None:
        cfg = self.cfg
        n, p, c = cfg.num_cams, cfg.max_radar_points, cfg.embed_dims
        if len(feats) != len(self.levels):
            raise SFFShapeError(
                f"feats has {len(feats)} levels; pass one map per FPN stride {cfg.fpn_strides}"
            )
        expected = {f"feats[{i}]": (n, c, *hw) for i, hw in enumerate(cfg.feature_sizes())}
        expected.update(
            radar_feats=(p, cfg.radar.out_channels), radar_points=(p, 7), radar_valid=(p,), ego2img=(n, 4, 4)
        )
        got = {f"feats[{i}]": f for i, f in enumerate(feats)}
        got.update(
            radar_feats=radar_feats, radar_points=radar_points, radar_valid=radar_valid, ego2img=ego2img
        )
        for name, shape in expected.items():
            if tuple(got[name].shape) != shape:
                raise SFFShapeError(
                    f"{name} has shape {tuple(got[name].shape)}, the config expects {shape}; "
                    "build the inputs from sparc.spec for this config"
                )
