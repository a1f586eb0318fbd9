"""Perspective aggregation (Far3D / SparseBEV style): deformable bilinear sampling of the chosen views.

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

Sampling is one `sparc.ops.bilinear_bag_sum` per level: `grid_sample(align_corners=False)` semantics
with zero padding, each sample read in its own view and summed with the group weights. Its reference
reads the four bilinear corners as rows of the column-major features (`feature_table`); ONNX Runtime
runs it as one GridSample over the level's views stacked into one image, OpenVINO as corner rows into
its bag-sum kernel (sparc.export.ops). Geometry is float32; views a point is not visible in sample
nothing.
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.config import SpaRCConfig
from sparc.modules.embeddings import masked_softmax, mlp2
from sparc.modules.projection import project_points
from sparc.ops import bilinear_bag_sum, gather_rows

OFFSET_INIT_RANGE = 2.0  # metres; offset bias ~ U(-2, 2) (Far3D)


def feature_table(maps: list[torch.Tensor]) -> torch.Tensor:
    """Column-major maps [N, W_l, H_l, C] per level (SparseFrustumFusion's output) -> one row table
    [sum_l N*W_l*H_l, C]: level-major, then view, x, y."""
    return torch.cat([m.reshape(-1, m.shape[-1]) for m in maps], dim=0)  # (N*W*H, C) each


def level_offsets(num_cams: int, sizes: list[tuple[int, int]]) -> list[int]:
    """First table row of each level in `feature_table`."""
    offs, start = [], 0
    for h, w in sizes:
        offs.append(start)
        start += num_cams * h * w
    return offs


class PerspectiveAggregation(nn.Module):
    """Deformable multi-view, multi-level sampling around each query's reference point."""

    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        c = cfg.embed_dims
        self.points, self.groups = cfg.num_points, cfg.num_groups
        self.sizes = list(cfg.feature_sizes())
        self.offsets_row = level_offsets(cfg.num_cams, self.sizes)
        self.views = cfg.max_views_per_point  # views sampled per point (validated: 1..num_cams)
        self.cams = cfg.num_cams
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

    def sample(self, table: torch.Tensor, attn: torch.Tensor, view: torch.Tensor, uv: torch.Tensor):
        """Both levels' weighted samples summed, [Q, C]. attn [Q, G, P*V*L] (`view_weights`), view
        [Q, P, V] int64, uv [Q, P, V, 2] in [0, 1] (views the point is not visible in: outside)."""
        nq, g, lv = attn.shape[0], self.groups, len(self.sizes)
        attn = attn.reshape(nq, g, -1, lv)  # (Q, G, P*V, L)
        uv, view = uv.reshape(nq, -1, 2), view.reshape(nq, -1)  # (Q, P*V, 2), (Q, P*V)
        out = None
        for level, ((h, w), first_row) in enumerate(zip(self.sizes, self.offsets_row)):
            term = bilinear_bag_sum(table, uv, view, attn[..., level], first_row, h, w, self.cams)  # (Q, C)
            out = term if out is None else out + term
        return out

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
        uv = torch.where(visible[..., None], uv, torch.full_like(uv, -1.0))  # (Q, P, V, 2)
        out = self.sample(table, attn, view, uv)  # (Q, C)
        lost = dropped.reshape(nq, self.points).sum(1)  # (Q,)
        return self.out_proj(out), lost
