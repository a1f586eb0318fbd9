"""Per-column top-k of projected points (reference semantics of `sparc::ColumnTopK`)."""

import torch

from sparc.ops.knn import INVALID_DISTANCE
from sparc.ops.topk import ordered_topk


def column_topk(u: torch.Tensor, valid: torch.Tensor, centers: torch.Tensor, k: int):
    """For every view and column, the k points whose horizontal position is nearest the column centre.

    u [N, P] horizontal image coordinate of each point in each view (same unit as `centers`),
    valid [N, P] bool (in front of the camera, inside the image, a real point),
    centers [W] column centres.  Returns idx [N, W, k] int64 into P (nearest first; equal distances
    lower index first, as ONNX TopK) and sel_valid [N, W, k] bool (False where the view has fewer than
    k valid points).
    """
    dist = (u[:, None, :] - centers[None, :, None]).abs()  # (N, W, P)
    dist = torch.where(valid[:, None, :], dist, torch.full_like(dist, INVALID_DISTANCE))
    d, idx = ordered_topk(dist, k, dim=2, largest=False)  # (N, W, k)
    return idx, d < INVALID_DISTANCE * 0.5
