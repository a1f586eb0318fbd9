"""Top-k with a row gather (reference semantics of `sparc::TopKGather`)."""

import torch

from sparc.ops.gather import gather_rows
from sparc.ops.topk import ordered_topk


def topk_gather(scores: torch.Tensor, table: torch.Tensor, k: int, row_divisor: int = 1):
    """The k largest scores and the table rows they select.

    scores [S], table [R, F] with R * row_divisor == S (e.g. scores over queries x classes, rows per
    query: row_divisor = num_classes).  Returns top_scores [k] (descending; equal scores lower index
    first, as ONNX TopK), top_idx [k] int64 into S, and rows [k, F] = table[top_idx // row_divisor].
    """
    top_scores, top_idx = ordered_topk(scores, k, dim=0, largest=True)  # (k,)
    rows = gather_rows(table, top_idx // row_divisor)  # (k, F); int64 floor division exports exactly
    return top_scores, top_idx, rows
