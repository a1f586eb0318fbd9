"""k-nearest-neighbour search with a validity mask (reference semantics of `sparc::KNN`)."""

import torch

from sparc.ops.topk import ordered_topk

# Distance given to invalid keys: they sort after every valid key and are reported invalid.
INVALID_DISTANCE = 1e10


def knn(query: torch.Tensor, keys: torch.Tensor, key_valid: torch.Tensor, k: int):
    """Indices of the k nearest valid keys of each query (Euclidean, float32).

    query [Q, 3], keys [K, 3], key_valid [K] bool, k <= K.
    Returns idx [Q, k] int64 (nearest first; equal distances lower index first, as ONNX TopK) and
    nbr_valid [Q, k] bool; where a query has fewer than k valid keys the remaining slots point at
    invalid keys and are False in nbr_valid.
    """
    q = query.float()
    kk = keys.float()
    d2 = (q * q).sum(-1, keepdim=True) - 2.0 * q @ kk.T + (kk * kk).sum(-1)[None, :]  # (Q, K)
    d2 = torch.where(key_valid[None, :], d2.clamp_min(0.0), torch.full_like(d2, INVALID_DISTANCE))
    dist, idx = ordered_topk(d2, k, dim=1, largest=False)  # (Q, k)
    return idx, dist < INVALID_DISTANCE * 0.5
