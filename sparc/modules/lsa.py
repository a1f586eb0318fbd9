"""Local self-attention (paper, "Local Self-Attention"): each query attends to its k nearest keys.

The key set is all queries plus the temporal memory entries that are not queries. Neighbours are found
once per frame (`find_neighbours`, sparc.ops.knn on float32 positions, first decoder layer) and reused
by every layer. Keys and values are projected first and then gathered (flattened-index Gather), so the
cost is O(Q k C) instead of O(Q (Q + M) C).
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.ops import gather_rows, knn

MASKED_LOGIT = -1.0e4


def find_neighbours(query_xyz: torch.Tensor, key_xyz: torch.Tensor, key_valid: torch.Tensor, k: int):
    """idx [Q, k] into the keys and nbr_valid [Q, k] bool (positions in metres, float32)."""
    return knn(query_xyz.float(), key_xyz.float(), key_valid, k)


class LocalSelfAttention(nn.Module):
    """Multi-head attention over gathered neighbours; parameters mirror nn.MultiheadAttention's split
    q/k/v/out projections (value = key content without position, as in StreamPETR)."""

    def __init__(self, dims: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q_proj = nn.Linear(dims, dims)
        self.k_proj = nn.Linear(dims, dims)
        self.v_proj = nn.Linear(dims, dims)
        self.out_proj = nn.Linear(dims, dims)

    def forward(self, query, query_pos, key, key_pos, nbr_idx, nbr_valid):
        """query, query_pos [Q, C]; key, key_pos [K, C]; nbr_idx [Q, k] into K; nbr_valid [Q, k].
        Returns [Q, C] (before the residual)."""
        q_len, c = query.shape
        k = nbr_idx.shape[1]
        dh = c // self.heads
        q = self.q_proj(query + query_pos).reshape(q_len, self.heads, 1, dh)  # (Q, H, 1, dh)
        keys = gather_rows(self.k_proj(key + key_pos), nbr_idx)  # (Q, k, C)
        vals = gather_rows(self.v_proj(key), nbr_idx)  # (Q, k, C)
        keys = keys.reshape(q_len, k, self.heads, dh).permute(0, 2, 3, 1)  # (Q, H, dh, k)
        vals = vals.reshape(q_len, k, self.heads, dh).transpose(1, 2)  # (Q, H, k, dh)
        logits = torch.matmul(q, keys).float() * (dh ** -0.5)  # (Q, H, 1, k)
        valid = nbr_valid[:, None, None, :]  # (Q, 1, 1, k)
        logits = torch.where(valid, logits, torch.full_like(logits, MASKED_LOGIT))
        w = torch.softmax(logits, dim=-1) * valid.float()  # (Q, H, 1, k)
        out = torch.matmul(w.to(vals.dtype), vals)  # (Q, H, 1, dh)
        return self.out_proj(out.reshape(q_len, c))  # (Q, C)
