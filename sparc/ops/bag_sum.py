"""Per-group weighted sums of gathered table rows (reference semantics of `sparc::GroupedBagSum`).

The perspective aggregation's sample-and-sum: every query gathers S feature rows (sampling points x
views x levels x 4 bilinear corners) and sums them with one weight per group of C / G channels. As a
Gather then a MatMul it materialises the [B, S, C] gathered rows (118 MB per decoder layer for tiny)
and computes every group's weights against every group's channels (G times the useful work); a bag-sum
kernel (torch `embedding_bag`, OpenVINO `EmbeddingBagPackedSum`) reads each row where it lies and
writes only [B, C]. Measured on this CPU (tiny's shapes, 2 threads, forward): torch 72 -> 2.2 ms,
OpenVINO 42 -> 10 ms per decoder layer.
"""

import torch
from torch.nn import functional as F

from sparc.ops.gather import gather_rows


def grouped_bag_sum(table: torch.Tensor, idx: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """table [R, C], idx [B, S] int64 rows of `table`, weights [B, G, S] with C % G == 0 -> [B, C]:
    out[b, g*D:(g+1)*D] = sum_s weights[b, g, s] * table[idx[b, s], g*D:(g+1)*D], D = C / G.

    With gradients on (training) it runs as gather + matmul, whose backward is the fastest measured
    (bf16 autocast, forward + backward: 99 ms vs 151 ms for group-major rows and 229 ms for
    embedding_bag); without, as embedding_bag over the group-major rows. The two agree to float rounding.
    The output has the table's dtype (weights are cast to it)."""
    b, g, s = weights.shape
    r, c = table.shape
    w = weights.to(table.dtype)
    if torch.is_grad_enabled() and (table.requires_grad or weights.requires_grad):
        feats = gather_rows(table, idx)  # (B, S, C)
        out = torch.matmul(w, feats)  # (B, G, C): every group's weights on every group's channels
        own = torch.eye(g, dtype=out.dtype, device=out.device)[None, :, :, None]  # (1, G, G, 1)
        return (out.reshape(b, g, g, c // g) * own).sum(2).reshape(b, c)  # (B, C): its own group only
    rows = table.reshape(r, g, c // g).transpose(0, 1).reshape(g * r, c // g)  # (G*R, D) group-major
    bags = idx[:, None, :] + torch.arange(g, device=idx.device)[None, :, None] * r  # (B, G, S)
    out = F.embedding_bag(bags.reshape(b * g, s), rows, mode="sum", per_sample_weights=w.reshape(b * g, s))
    return out.reshape(b, c)  # (B*G, D) -> (B, C)
