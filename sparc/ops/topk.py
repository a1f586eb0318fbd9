"""torch.topk with ONNX TopK's tie rule: of equal values, the lower index first (and kept at the k-th place).

Every sparc op's reference selects through `ordered_topk`, so the torch model and an exported graph (whose
sparc ops decompose into ONNX TopK) pick the same entries when values tie exactly. torch.topk leaves ties
in no defined order; measured on a partly trained tiny: two radar points exactly 1.8372803 px either side
of an SFF column centre tied for the column's 16th slot, torch kept the higher index and ONNX Runtime the
lower, and that one column moved 40% of the decoder's detections by up to 5e-4 in score.
"""

from __future__ import annotations

import torch


def ordered_topk(x: torch.Tensor, k: int, dim: int, largest: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """torch.topk(x, k, dim, largest, sorted=True) with ties broken toward the lower index along `dim`.

    Returns values and int64 indices ([..., k, ...] in x's layout). Values are finite (NaN has no order
    in either rule). A tie shows as two equal neighbours among the k + 1 best; only such rows are
    re-sorted stably: rare for float distances and scores, but every row whose k-th value is a fill value
    (INVALID_DISTANCE where fewer than k keys are valid) is one. Under torch.compile every row is sorted
    stably instead (`_stable_topk`, the same selection): the eager path's data-dependent branch and masked
    rows break the graph (measured: 39 graph breaks and 29 recompiles over a decoder's warm-up).
    """
    n = x.shape[dim]
    if torch.compiler.is_compiling():
        return _stable_topk(x, k, dim, largest)
    values, idx = torch.topk(x, min(k + 1, n), dim=dim, largest=largest, sorted=True)  # one past the k-th
    vs = values.movedim(dim, -1)  # (..., k + 1)
    tied = (vs[..., 1:] == vs[..., :-1]).any(-1)  # (...,): equal neighbours among the k, or the k-th and next
    values, idx = values.narrow(dim, 0, k), idx.narrow(dim, 0, k)
    if not bool(tied.any()):
        return values, idx
    rows = tied.reshape(-1)  # (R,)
    xs = x.movedim(dim, -1).reshape(-1, n)  # (R, n)
    stable = torch.sort(xs[rows], dim=-1, descending=largest, stable=True)
    flat = idx.movedim(dim, -1).reshape(-1, k).clone()  # (R, k)
    flat[rows] = stable.indices[:, :k]
    shape = (*vs.shape[:-1], k)
    return values, flat.reshape(shape).movedim(-1, dim)  # sorted values do not depend on the tie order


def _stable_topk(x: torch.Tensor, k: int, dim: int, largest: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """The k best along `dim` from a stable sort of the whole row: lower index first among equal values."""
    values, idx = torch.sort(x, dim=dim, descending=largest, stable=True)
    return values.narrow(dim, 0, k), idx.narrow(dim, 0, k)
