"""Per-group weighted sums of bilinear samples of one feature level (reference semantics of
`sparc::BilinearBagSum`).

Perspective aggregation samples each (query, point, view) on every FPN level at a sub-pixel position of
one camera's map and sums the samples with one weight per group of C / G channels. The reference reads
the four bilinear corners as rows of the column-major feature table (`bilinear_corners`) and sums them
with the corner weights folded into the group weights, in one `grouped_bag_sum`. The exported op keeps the
sampling whole, so each backend picks its form: ONNX Runtime runs it as one GridSample over the views
stacked into one image (no gathered [B, 4S, C] rows; sparc.export.ops), OpenVINO as the corner rows
into its bag-sum kernel.
"""

import torch

from sparc.ops.bag_sum import grouped_bag_sum


def bilinear_corners(uv: torch.Tensor, view: torch.Tensor, size: tuple[int, int], offset: int):
    """Table rows and weights of the 4 bilinear corners, grid_sample(align_corners=False, zeros).

    uv [...,2] in [0, 1] of the image (u along the width), view [...] int64, size (H, W) of the level,
    offset its first table row; the level's rows are (view, x, y), column-major maps. Returns idx [..., 4] int64 and w [..., 4] float32 (0 for corners off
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
    idx = offset + view[..., None] * (h * w) + xi * h + yi  # (..., 4): rows (view, x, y)
    return idx, torch.where(inside, wts, torch.zeros_like(wts))


def bilinear_bag_sum(
    table: torch.Tensor,
    uv: torch.Tensor,
    view: torch.Tensor,
    weights: torch.Tensor,
    offset: int,
    height: int,
    width: int,
    cams: int,
) -> torch.Tensor:
    """table [R, C]: rows (view, x, y) of one level's column-major [cams, width, height] maps from row
    `offset` (see sparc.modules.perspective.feature_table); uv [B, S, 2] in [0, 1] of the view (u along the width);
    view [B, S] int64; weights [B, G, S] -> [B, C]:
    out[b, g*D:(g+1)*D] = sum_s weights[b, g, s] * sample(view[b, s], uv[b, s])[g*D:(g+1)*D], D = C / G,
    where sample is grid_sample(align_corners=False, padding zeros) of that view's map.

    `cams` is not needed here (the rows say where each view lies); the exported op's GridSample form
    stacks the level's `cams` maps into one image."""
    del cams
    b, g, s = weights.shape
    idx, bil = bilinear_corners(uv, view, (height, width), offset)  # (B, S, 4) each
    w = weights[..., None] * bil[:, None]  # (B, G, S, 4)
    return grouped_bag_sum(table, idx.reshape(b, s * 4), w.reshape(b, g, s * 4))
