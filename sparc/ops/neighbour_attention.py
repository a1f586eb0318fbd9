"""Multi-head attention of each query over its k neighbours' rows of a key and a value table
(reference semantics of `sparc::NeighbourAttention`; the decoder's local self-attention).

The key and value tables are split into heads before the gather (R table rows, not the Q*k gathered
ones, are transposed), then per head one batched matmul of each query with its gathered keys and one of
the softmax weights with the gathered values. The logits and the softmax are float32 whatever the
tables' precision; neighbours marked invalid weigh exactly 0 (`masked_softmax`).
"""

import torch

from sparc.modules.embeddings import masked_softmax


def gather_heads(table: torch.Tensor, nbr_idx: torch.Tensor, heads: int) -> torch.Tensor:
    """table [R, C], nbr_idx [Q, k] -> [H, Q, k, C / H] (one Gather on axis 1)."""
    r, c = table.shape
    split = table.reshape(r, heads, c // heads).transpose(0, 1)  # (H, R, dh)
    flat = torch.index_select(split, 1, nbr_idx.reshape(-1))  # (H, Q*k, dh)
    return flat.reshape(heads, *nbr_idx.shape, c // heads)  # (H, Q, k, dh)


def neighbour_attention(
    q: torch.Tensor,
    keys: torch.Tensor,
    vals: torch.Tensor,
    nbr_idx: torch.Tensor,
    nbr_valid: torch.Tensor,
    heads: int,
) -> torch.Tensor:
    """q [Q, C] (already scaled by (C / heads)^-0.5), keys / vals [R, C], nbr_idx [Q, k] int64 into the
    R rows, nbr_valid [Q, k] bool -> [Q, C]: per head h (channels h*dh .. (h+1)*dh, dh = C / heads),
    out[i, h] = sum_j w[h, i, j] vals[nbr_idx[i, j], h], w = masked softmax over j of
    q[i, h] . keys[nbr_idx[i, j], h] (a query without a valid neighbour gets 0)."""
    q_len, c = q.shape
    k = gather_heads(keys, nbr_idx, heads)  # (H, Q, k, dh)
    v = gather_heads(vals, nbr_idx, heads)  # (H, Q, k, dh)
    qh = q.reshape(q_len, heads, 1, c // heads).transpose(0, 1)  # (H, Q, 1, dh)
    logits = torch.matmul(qh, k.transpose(-1, -2)).float()  # (H, Q, 1, k)
    w = masked_softmax(logits, nbr_valid[None, :, None, :], dim=-1)  # (H, Q, 1, k)
    out = torch.matmul(w.to(v.dtype), v)  # (H, Q, 1, dh)
    return out.transpose(0, 1).reshape(q_len, c)  # (Q, C)
