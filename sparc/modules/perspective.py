"""Perspective aggregation (Far3D / SparseBEV style) with a Gather-based bilinear sampler.

Each query predicts `num_points` metric offsets around its 3D reference point. Every sampling point is
projected into all views; only its `cfg.max_views_per_point` best views are kept (visible first, then
the one nearest the image centre), and views where it is not visible are masked. A point visible in
more views than that loses the rest; `forward` counts those points per query (the decoder reports the
frame's total as `views_dropped`), so a cap too small for the rig never goes unseen. Features are
sampled bilinearly on both FPN levels and summed with weights from a softmax over views x levels x
points per group (`num_groups` groups of C / G channels). The weight head sees query + query_pos + a
camera embedding (MLP + LN of the flattened top 3x4 of ego2img); it is linear, so the camera term is
computed once per camera and added (exactly Linear(query + pos + cam)). The offset and weight heads
read the same input and run as one GEMM over their stacked weights.

Sampling reads rows of the NHWC features (`feature_table`) at the four bilinear corners, with zero
padding and `grid_sample(align_corners=False)` semantics, and sums them with the group weights in one
`sparc.ops.grouped_bag_sum` (a bag-sum kernel where the backend has one, Gather + MatMul otherwise);
ONNX Runtime's GridSample is much slower on CPU and would sample every view. Geometry is float32.
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.config import SpaRCConfig
from sparc.modules.embeddings import masked_softmax, mlp2
from sparc.modules.projection import project_points
from sparc.ops import gather_rows, grouped_bag_sum

OFFSET_INIT_RANGE = 2.0  # metres; offset bias ~ U(-2, 2) (Far3D)


def feature_table(feats: list[torch.Tensor]) -> torch.Tensor:
    """[N, C, H_l, W_l] per level -> one row table [sum_l N*H_l*W_l, C] (level-major, then view, y, x)."""
    rows = [f.permute(0, 2, 3, 1).reshape(-1, f.shape[1]) for f in feats]  # (N*H*W, C) each
    return torch.cat(rows, dim=0)


def level_offsets(num_cams: int, sizes: list[tuple[int, int]]) -> list[int]:
    """First table row of each level in `feature_table`."""
    offs, start = [], 0
    for h, w in sizes:
        offs.append(start)
        start += num_cams * h * w
    return offs


def bilinear_corners(uv: torch.Tensor, view: torch.Tensor, size: tuple[int, int], offset: int):
    """Table rows and weights of the 4 bilinear corners, grid_sample(align_corners=False, zeros).

    uv [...,2] in [0, 1] of the image (u along the width), view [...] int64, size (H, W) of the level,
    offset its first table row. Returns idx [..., 4] int64 and w [..., 4] float32 (0 for corners off
    the map; idx is then clamped to a valid row).
    """
    h, w = size
    x = (uv[..., 0].float() * w - 0.5).clamp(-2.0, w + 1.0)  # (...,): clamped far outside, still zero
    y = (uv[..., 1].float() * h - 0.5).clamp(-2.0, h + 1.0)
    x0, y0 = torch.floor(x), torch.floor(y)
    fx, fy = x - x0, y - y0
    xs = torch.stack([x0, x0 + 1, x0, x0 + 1], dim=-1)  # (..., 4)
    ys = torch.stack([y0, y0, y0 + 1, y0 + 1], dim=-1)
    wts = torch.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], dim=-1)
    inside = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
    xi = xs.clamp(0, w - 1).to(torch.int64)
    yi = ys.clamp(0, h - 1).to(torch.int64)
    idx = offset + view[..., None] * (h * w) + yi * w + xi  # (..., 4)
    return idx, torch.where(inside, wts, torch.zeros_like(wts))


def bilinear_sample(table: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """table [R, C], idx/w [S, 4] -> [S, C] (the corners' weighted sum)."""
    corners = gather_rows(table, idx)  # (S, 4, C)
    return (corners * w[..., None].to(corners.dtype)).sum(1)


class PerspectiveAggregation(nn.Module):
    """Deformable multi-view, multi-level sampling around each query's reference point."""

    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        c = cfg.embed_dims
        self.points, self.groups = cfg.num_points, cfg.num_groups
        self.sizes = list(cfg.feature_sizes())
        self.offsets_row = level_offsets(cfg.num_cams, self.sizes)
        self.views = cfg.max_views_per_point  # views sampled per point (validated: 1..num_cams)
        self.image_size = tuple(cfg.image_size)
        self.offset = nn.Linear(c, self.points * 3)
        self.weight = nn.Linear(c, self.groups * len(self.sizes) * self.points)
        self.cam_embed = nn.Sequential(mlp2(12, c // 2, c), nn.LayerNorm(c))
        self.out_proj = nn.Linear(c, c)
        nn.init.zeros_(self.offset.weight)
        nn.init.uniform_(self.offset.bias, -OFFSET_INIT_RANGE, OFFSET_INIT_RANGE)
        nn.init.zeros_(self.weight.weight)
        nn.init.zeros_(self.weight.bias)

    def select_views(self, pts: torch.Tensor, ego2img: torch.Tensor):
        """pts [S, 3] metres -> view [S, V] int64, uv [S, V, 2] in [0, 1], visible [S, V] bool and
        dropped [S] bool (the point is visible in more than V views: the others are not sampled)."""
        hi, wi = self.image_size
        uv, _, in_front = project_points(pts, ego2img, self.image_size)  # (N, S, 2), (N, S)
        scale = torch.tensor([wi, hi], dtype=torch.float32, device=pts.device)
        uv = (uv / scale).transpose(0, 1)  # (S, N, 2) in [0, 1] inside the image
        inside = (uv >= 0).all(-1) & (uv < 1).all(-1) & in_front.transpose(0, 1)  # (S, N)
        centred = 2.0 - (uv - 0.5).abs().sum(-1)  # (S, N): higher nearer the image centre
        score = torch.where(inside, centred, torch.full_like(centred, -1.0))
        best, view = torch.topk(score, self.views, dim=1)  # (S, V)
        s, n = uv.shape[:2]
        flat = torch.arange(s, device=pts.device)[:, None] * n + view  # (S, V) rows of (S*N)
        dropped = inside.sum(1) > self.views  # (S,)
        return view, gather_rows(uv.reshape(s * n, 2), flat), best > 0, dropped

    def camera_term(self, ego2img: torch.Tensor) -> torch.Tensor:
        """The weight head's per-frame camera term [N*P, L*G] (Linear of the camera embedding, no bias),
        rows (view, point), columns (level, group). ego2img [N, 4, 4]."""
        lv, g, npt = len(self.sizes), self.groups, self.points
        cam = self.cam_embed(ego2img[:, :3, :].reshape(-1, 12).to(self.weight.weight.dtype))  # (N, C)
        wc = nn.functional.linear(cam, self.weight.weight)  # (N, G*L*P)
        return wc.reshape(-1, g, lv, npt).permute(0, 3, 2, 1).reshape(-1, lv * g)  # (N*P, L*G)

    def view_weights(
        self, wq: torch.Tensor, cam_term: torch.Tensor, view: torch.Tensor, visible: torch.Tensor
    ):
        """Softmax weights [Q, G, P*V*L] over (point, view, level) per group; invisible views weigh 0.

        wq [Q, G*L*P] = self.weight(query + query_pos), cam_term [N*P, L*G] (`camera_term`),
        view/visible [Q, P, V]."""
        nq, npt, nv = view.shape
        lv, g = len(self.sizes), self.groups
        wq = wq.reshape(nq, g, lv, npt).permute(0, 3, 2, 1)  # (Q, P, L, G)
        rows = view * npt + torch.arange(npt, device=view.device)[None, :, None]  # (Q, P, V)
        logits = wq[:, :, None] + gather_rows(cam_term, rows).reshape(nq, npt, nv, lv, g)  # (Q, P, V, L, G)
        logits = logits.permute(0, 4, 1, 2, 3).reshape(nq, g, -1)  # (Q, G, P*V*L)
        mask = visible[:, None, :, :, None].expand(nq, 1, npt, nv, lv).reshape(nq, 1, -1)  # (Q, 1, P*V*L)
        return masked_softmax(logits, mask, dim=-1)

    def corners(self, view: torch.Tensor, uv: torch.Tensor):
        """Bilinear rows/weights of every (point, view, level): idx, w [Q, P, V, L, 4]."""
        per_level = [bilinear_corners(uv, view, size, off) for size, off in zip(self.sizes, self.offsets_row)]
        idx = torch.stack([i for i, _ in per_level], dim=3)  # (Q, P, V, L, 4)
        w = torch.stack([w for _, w in per_level], dim=3)  # (Q, P, V, L, 4)
        return idx, w

    def forward(self, query, query_pos, ref_xyz, table, ego2img, cam_term=None):
        """query, query_pos [Q, C]; ref_xyz [Q, 3] metres; table = feature_table(feats); ego2img
        [N, 4, 4]; cam_term: `camera_term(ego2img)` when the caller computed it once per frame.
        Returns ([Q, C] before the residual, [Q] int64: the query's sampling points that were visible in
        more than `max_views_per_point` views)."""
        nq, n_off = query.shape[0], self.points * 3
        w = torch.cat([self.offset.weight, self.weight.weight])  # (P*3 + G*L*P, C): both heads, one GEMM
        heads = nn.functional.linear(query + query_pos, w, torch.cat([self.offset.bias, self.weight.bias]))
        offsets = heads[:, :n_off].float().reshape(nq, self.points, 3)  # (Q, P, 3) metres
        pts = ref_xyz.float()[:, None, :] + offsets  # (Q, P, 3)
        view, uv, visible, dropped = self.select_views(pts.reshape(-1, 3), ego2img)  # (Q*P, V), ...
        view = view.reshape(nq, self.points, self.views)  # (Q, P, V)
        uv = uv.reshape(nq, self.points, self.views, 2)  # (Q, P, V, 2)
        visible = visible.reshape(nq, self.points, self.views)  # (Q, P, V)
        cam_term = self.camera_term(ego2img) if cam_term is None else cam_term  # (N*P, L*G)
        attn = self.view_weights(heads[:, n_off:], cam_term, view, visible)  # (Q, G, P*V*L)
        idx, bil = self.corners(view, uv)  # (Q, P, V, L, 4) each
        w = attn[..., None] * bil.reshape(nq, 1, -1, 4)  # (Q, G, P*V*L, 4)
        # (Q, C): per group, the weighted sum of its channels of the S = P*V*L*4 sampled rows
        out = grouped_bag_sum(table, idx.reshape(nq, -1), w.reshape(nq, self.groups, -1))
        lost = dropped.reshape(nq, self.points).sum(1)  # (Q,)
        return self.out_proj(out), lost
