"""Local self-attention (paper, "Local Self-Attention"): each query attends to its k nearest keys.

The key set is all queries plus the temporal memory entries that are not queries. Neighbours are found
once per frame (`find_neighbours`, sparc.ops.knn on float32 positions, first decoder layer) and reused
by every layer. Keys and values are projected first and then gathered (flattened-index Gather), so the
cost is O(Q k C) instead of O(Q (Q + M) C).
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.modules.embeddings import masked_softmax
from sparc.ops import gather_rows, knn


def find_neighbours(query_xyz: torch.Tensor, key_xyz: torch.Tensor, key_valid: torch.Tensor, k: int):
    """idx [Q, k] into the keys and nbr_valid [Q, k] bool (positions in metres, float32)."""
    return knn(query_xyz.float(), key_xyz.float(), key_valid, k)


def grouped_neighbours(
    dn_xyz: torch.Tensor,
    dn_group: torch.Tensor,
    match_xyz: torch.Tensor,
    match_valid: torch.Tensor,
    mem_xyz: torch.Tensor,
    mem_valid: torch.Tensor,
    k: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Training only (query denoising, sparc.train.denoising): the k nearest keys of each denoising
    query among [matching queries; denoising queries; memory keys] (that key order), among the denoising
    ones only those of its own group: idx [D, k], valid [D, k]. Positions in metres: dn_xyz [D, 3],
    match_xyz [Q, 3], mem_xyz [K, 3]; dn_group [D]; match_valid [Q], mem_valid [K] bool."""
    keys = torch.cat([match_xyz, dn_xyz, mem_xyz], dim=0).float()  # (Q + D + K, 3)
    same = dn_group[:, None] == dn_group[None, :]  # (D, D)
    q, d = match_xyz.shape[0], dn_xyz.shape[0]
    allowed = torch.cat(
        [match_valid[None].expand(d, q), same, mem_valid[None].expand(d, mem_xyz.shape[0])], dim=1
    )  # (D, Q + D + K)
    dist = torch.cdist(dn_xyz.float(), keys).masked_fill(~allowed, float("inf"))  # (D, Q + D + K)
    top, idx = torch.topk(dist, k, dim=1, largest=False)  # (D, k)
    return idx, torch.isfinite(top)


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
        head_mask = torch.eye(heads).repeat_interleave(dims // heads, dim=0)  # (C, H): channel c in head h
        self.register_buffer("head_mask", head_mask, persistent=False)

    def forward(self, query, query_pos, key, key_pos, nbr_idx, nbr_valid):
        """query, query_pos [Q, C]; key, key_pos [K, C]; nbr_idx [Q, k] into K; nbr_valid [Q, k].
        Returns [Q, C] (before the residual).

        Heads without transposing the gathered [Q, k, C] tensors: q is spread into a block matrix
        [Q, C, H] (head h's channels in column h), so one batched matmul gives all head logits, and the
        weighted values' per-head blocks are picked from [Q, H, C] by a one-hot head mask."""
        q_len, c = query.shape
        dh = c // self.heads
        mask = self.head_mask.to(query.dtype)  # (C, H)
        q = self.q_proj(query + query_pos) * (dh**-0.5)  # (Q, C)
        keys = gather_rows(self.k_proj(key + key_pos), nbr_idx)  # (Q, k, C)
        vals = gather_rows(self.v_proj(key), nbr_idx)  # (Q, k, C)
        logits = torch.matmul(keys, q[:, :, None] * mask).float()  # (Q, k, H)
        w = masked_softmax(logits, nbr_valid[:, :, None], dim=1)  # (Q, k, H)
        out = torch.matmul(w.transpose(1, 2).to(vals.dtype), vals)  # (Q, H, C)
        out = (out * mask.T[None]).sum(1)  # (Q, C): head h's own channels
        return self.out_proj(out)
