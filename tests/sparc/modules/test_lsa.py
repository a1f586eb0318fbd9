"""Local self-attention over each query's k nearest keys."""

import torch
from torch import nn

from sparc.modules.lsa import LocalSelfAttention, find_neighbours

torch.set_num_threads(2)

C, HEADS = 32, 4


def _setup(num_q: int = 6, num_k: int = 15, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    lsa = LocalSelfAttention(C, HEADS).eval()
    x = dict(
        query=torch.randn(num_q, C, generator=g),
        query_pos=torch.randn(num_q, C, generator=g),
        key=torch.randn(num_k, C, generator=g),
        key_pos=torch.randn(num_k, C, generator=g),
    )
    xyz = torch.randn(num_k, 3, generator=g) * 10
    mha = nn.MultiheadAttention(C, HEADS)
    with torch.no_grad():
        mha.in_proj_weight.copy_(torch.cat([lsa.q_proj.weight, lsa.k_proj.weight, lsa.v_proj.weight]))
        mha.in_proj_bias.copy_(torch.cat([lsa.q_proj.bias, lsa.k_proj.bias, lsa.v_proj.bias]))
        mha.out_proj.load_state_dict(lsa.out_proj.state_dict())
    return lsa, mha, x, xyz


def test_lsa_with_k_equal_to_all_keys_equals_global_attention():
    lsa, mha, x, xyz = _setup()
    num_q, num_k = x["query"].shape[0], x["key"].shape[0]
    idx, ok = find_neighbours(xyz[:num_q], xyz, torch.ones(num_k, dtype=torch.bool), num_k)
    with torch.no_grad():
        out = lsa(**x, nbr_idx=idx, nbr_valid=ok)
        ref, _ = mha(x["query"] + x["query_pos"], x["key"] + x["key_pos"], x["key"])
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)


def test_lsa_ignores_invalid_keys_like_a_key_padding_mask():
    lsa, mha, x, xyz = _setup()
    num_q, num_k = x["query"].shape[0], x["key"].shape[0]
    valid = torch.ones(num_k, dtype=torch.bool)
    valid[num_q::2] = False  # some non-query keys (e.g. empty memory slots) are invalid
    idx, ok = find_neighbours(xyz[:num_q], xyz, valid, num_k)
    with torch.no_grad():
        out = lsa(**x, nbr_idx=idx, nbr_valid=ok)
        ref, _ = mha(x["query"] + x["query_pos"], x["key"] + x["key_pos"], x["key"], key_padding_mask=~valid)
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)


def test_lsa_attends_only_to_the_k_nearest_keys():
    lsa, _, x, xyz = _setup()
    num_q, num_k = x["query"].shape[0], x["key"].shape[0]
    idx, ok = find_neighbours(xyz[:num_q], xyz, torch.ones(num_k, dtype=torch.bool), 4)
    far = torch.ones(num_q, num_k, dtype=torch.bool)
    far[torch.arange(num_q)[:, None], idx] = False
    assert far.all(0).any()
    changed = dict(x, key=x["key"].clone())
    changed["key"][far.all(0)] += 100.0  # keys that are no query's neighbour
    with torch.no_grad():
        out, out_changed = (lsa(**d, nbr_idx=idx, nbr_valid=ok) for d in (x, changed))
    torch.testing.assert_close(out, out_changed)


def _reference_lsa(lsa, query, query_pos, key, key_pos, nbr_idx, nbr_valid):
    """The straightforward LSA: every key projected, gathered per query, per-head softmax over the
    neighbours with the invalid ones at weight 0 (an all-invalid row gives out_proj's bias)."""
    q_len, c = query.shape
    dh = c // lsa.heads
    q = (lsa.q_proj(query + query_pos) * dh**-0.5).reshape(q_len, lsa.heads, 1, dh)  # (Q, H, 1, dh)
    k = lsa.k_proj(key + key_pos)[nbr_idx].reshape(q_len, -1, lsa.heads, dh).transpose(1, 2)  # (Q, H, k, dh)
    v = lsa.v_proj(key)[nbr_idx].reshape(q_len, -1, lsa.heads, dh).transpose(1, 2)  # (Q, H, k, dh)
    logits = (q @ k.transpose(-1, -2)).masked_fill(~nbr_valid[:, None, None], float("-inf"))  # (Q, H, 1, k)
    w = torch.nan_to_num(torch.softmax(logits, -1))  # (Q, H, 1, k): an all-invalid row is 0
    return lsa.out_proj((w @ v).reshape(q_len, c))


def test_lsa_equals_the_straightforward_reference_with_invalid_neighbours():
    lsa, _, x, xyz = _setup(num_q=6, num_k=15)
    g = torch.Generator().manual_seed(1)
    idx = torch.randint(0, 15, (6, 5), generator=g)
    ok = torch.rand(6, 5, generator=g) > 0.4
    ok[2] = False  # a query without any valid neighbour
    with torch.no_grad():
        out, ref = lsa(**x, nbr_idx=idx, nbr_valid=ok), _reference_lsa(lsa, **x, nbr_idx=idx, nbr_valid=ok)
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)


def test_attend_on_per_frame_memory_keys_equals_attention_over_the_concatenated_keys():
    from sparc.modules.lsa import memory_keys

    lsas = [LocalSelfAttention(C, HEADS).eval() for _ in range(3)]
    g = torch.Generator().manual_seed(2)
    query, query_pos = torch.randn(6, C, generator=g), torch.randn(6, C, generator=g)
    mem, mem_pos = torch.randn(9, C, generator=g), torch.randn(9, C, generator=g)
    idx, ok = torch.randint(0, 15, (6, 5), generator=g), torch.rand(6, 5, generator=g) > 0.3
    key, key_pos = torch.cat([query, mem]), torch.cat([query_pos, mem_pos])  # (Q + K, C)
    with torch.no_grad():
        for lsa, kv in zip(lsas, memory_keys(lsas, mem, mem_pos)):
            out = lsa.attend(query, query_pos, kv, idx, ok)
            torch.testing.assert_close(
                out, lsa(query, query_pos, key, key_pos, idx, ok), atol=1e-6, rtol=1e-5
            )
