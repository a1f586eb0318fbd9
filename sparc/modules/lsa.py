"""Local self-attention (paper, "Local Self-Attention"): each query attends to its k nearest keys.

The key set is all queries plus the temporal memory entries that are not queries. Neighbours are found
once per frame (`find_neighbours`, sparc.ops.knn on float32 positions, first decoder layer) and reused
by every layer. Keys and values are projected first and then gathered (`sparc.ops.neighbour_attention`,
one op the export keeps whole, so OpenVINO runs it as a native kernel), so the cost is O(Q k C) instead
of O(Q (Q + M) C); the memory keys' projections are per-frame (`memory_keys`, computed for all layers
before the layer loop).
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.ops import knn, neighbour_attention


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


def memory_keys(
    lsas, mem_key: torch.Tensor, mem_key_pos: torch.Tensor
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The per-frame projections of the memory keys for every layer's LSA (`lsas`, in layer order):
    (keys, values) [K, C] each, from one GEMM over the stacked k_proj and one over the stacked v_proj
    weights. mem_key, mem_key_pos [K, C] (memory entries that are keys only)."""
    n, (m, c) = len(lsas), mem_key.shape
    k = nn.functional.linear(
        mem_key + mem_key_pos,
        torch.cat([a.k_proj.weight for a in lsas]),
        torch.cat([a.k_proj.bias for a in lsas]),
    )  # (K, L*C)
    v = nn.functional.linear(
        mem_key, torch.cat([a.v_proj.weight for a in lsas]), torch.cat([a.v_proj.bias for a in lsas])
    )  # (K, L*C)
    k, v = k.reshape(m, n, c), v.reshape(m, n, c)  # (K, L, C) each
    return [(k[:, i], v[:, i]) for i in range(n)]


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
        Returns [Q, C] (before the residual). Every key is projected here (the decoder's keys are the
        queries and the memory, whose projections `attend` takes per frame)."""
        q_len, c = query.shape
        dh = c // self.heads
        q = self.q_proj(query + query_pos) * (dh**-0.5)  # (Q, C)
        return self._attend(q, self.k_proj(key + key_pos), self.v_proj(key), nbr_idx, nbr_valid)

    def attend(self, query, query_pos, mem_kv, nbr_idx, nbr_valid):
        """The decoder's LSA: keys are [queries; memory keys], mem_kv = this layer's (keys, values) [K, C]
        of the memory keys (`memory_keys`). The queries' q and k share their input and come from one
        GEMM over the stacked q_proj and k_proj weights. Returns [Q, C] (before the residual)."""
        q_len, c = query.shape
        w_qk = torch.cat([self.q_proj.weight, self.k_proj.weight])  # (2C, C)
        qk = nn.functional.linear(query + query_pos, w_qk, torch.cat([self.q_proj.bias, self.k_proj.bias]))
        keys = torch.cat([qk[:, c:], mem_kv[0]], dim=0)  # (Q + K, C)
        vals = torch.cat([self.v_proj(query), mem_kv[1]], dim=0)  # (Q + K, C)
        q = qk[:, :c] * (c // self.heads) ** -0.5  # (Q, C)
        return self._attend(q, keys, vals, nbr_idx, nbr_valid)

    def _attend(self, q, keys, vals, nbr_idx, nbr_valid):
        """q [Q, C] (scaled), keys/vals [R, C] projected; the attention over each query's neighbours
        (`sparc.ops.neighbour_attention`), then the output projection."""
        return self.out_proj(neighbour_attention(q, keys, vals, nbr_idx, nbr_valid, self.heads))  # (Q, C)
