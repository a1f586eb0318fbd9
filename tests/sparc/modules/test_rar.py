"""Range-adaptive radar attention: softmax(q k^T / sqrt(d) - alpha * ||p_q - p_k|| / r_max) v."""

import pytest
import torch
from torch import nn

from sparc.config import reduced_config
from sparc.modules.rar import (
    OFFSET_SCALE,
    RangeAdaptiveRadarAttention,
    radar_keys,
    range_bias,
    weighted_offsets,
)

torch.set_num_threads(2)


def _setup(alpha: float, seed: int = 0):
    cfg = reduced_config("tiny", rar_alpha_init=alpha)
    g = torch.Generator().manual_seed(seed)
    c, q, p = cfg.embed_dims, 7, 30
    rar = RangeAdaptiveRadarAttention(cfg).eval()
    args = dict(
        query=torch.randn(q, c, generator=g),
        query_pos=torch.randn(q, c, generator=g),
        query_xyz=torch.randn(q, 3, generator=g) * 20,
        radar=torch.randn(p, c, generator=g),
        radar_pos=torch.randn(p, c, generator=g),
        radar_xyz=torch.randn(p, 3, generator=g) * 20,
        radar_valid=torch.rand(p, generator=g) > 0.3,
    )
    return cfg, rar, args


def test_rar_with_zero_alpha_equals_plain_multihead_attention():
    cfg, rar, a = _setup(alpha=0.0)
    mha = nn.MultiheadAttention(cfg.embed_dims, cfg.rar_heads)
    with torch.no_grad():
        mha.in_proj_weight.copy_(torch.cat([rar.q_proj.weight, rar.k_proj.weight, rar.v_proj.weight]))
        mha.in_proj_bias.copy_(torch.cat([rar.q_proj.bias, rar.k_proj.bias, rar.v_proj.bias]))
        mha.out_proj.load_state_dict(rar.out_proj.state_dict())
        ref, _ = mha(
            a["query"] + a["query_pos"],
            a["radar"] + a["radar_pos"],
            a["radar"],
            key_padding_mask=~a["radar_valid"],
        )
        out = rar(**a)
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)


def test_larger_alpha_moves_attention_weight_to_nearer_points():
    cfg, rar, a = _setup(alpha=0.0)
    dist = torch.cdist(a["query_xyz"], a["radar_xyz"])  # (Q, P)
    mean_dist = []
    for alpha in (0.0, 2.0, 8.0, 32.0):
        with torch.no_grad():
            rar.alpha.fill_(alpha)
            w = rar.attention_weights(*a.values())  # (H, Q, P)
        mean_dist.append((w * dist[None]).sum(-1))  # (H, Q): attention-weighted distance
    for nearer, farther in zip(mean_dist[1:], mean_dist[:-1]):
        assert (nearer < farther).all()


def test_padded_radar_slots_do_not_change_the_output():
    cfg, rar, a = _setup(alpha=1.0)
    pad = ~a["radar_valid"]
    other = {k: v.clone() for k, v in a.items()}
    other["radar"][pad] = 1e3
    other["radar_pos"][pad] = -1e3
    other["radar_xyz"][pad] = 0.0  # next to every query
    with torch.no_grad():
        assert torch.equal(rar(**a), rar(**other))
        assert (rar.attention_weights(*a.values())[:, :, pad] < 1e-20).all()


def test_frame_without_radar_gives_a_zero_update():
    cfg, rar, a = _setup(alpha=1.0)
    a["radar_valid"] = torch.zeros_like(a["radar_valid"])
    with torch.no_grad():
        out = rar(**a)
    torch.testing.assert_close(out, rar.out_proj.bias.expand_as(out))


def test_default_alpha_is_half_the_range_a_logit_per_two_metres():
    from sparc.config import get_config

    cfg = get_config("tiny")
    rar = RangeAdaptiveRadarAttention(cfg)
    assert cfg.rar_alpha_init is None and abs(float(rar.alpha.detach()) - cfg.r_max / 2) < 1e-5
    bias = range_bias(
        torch.zeros(1, 3), torch.tensor([[0.0, 0, 0], [2.0, 0, 0]]), rar.alpha.detach(), cfg.r_max
    )
    assert abs(float(bias[0, 0] - bias[0, 1]) - 1.0) < 1e-4


def _reference_rar(rar, query, query_pos, query_xyz, radar, radar_pos, radar_xyz, radar_valid):
    """The straightforward RAR (the layer-by-layer code before the per-frame terms were hoisted): per
    layer projections, the bias masked by a Where, a softmax floored 60 below the row maximum."""
    q_len, c = query.shape
    dh = c // rar.heads
    q = (rar.q_proj(query + query_pos) * dh**-0.5).reshape(q_len, rar.heads, dh).transpose(0, 1)
    k = rar.k_proj(radar + radar_pos).reshape(-1, rar.heads, dh).transpose(0, 1)  # (H, P, dh)
    bias = range_bias(query_xyz, radar_xyz, rar.alpha, rar.r_max)  # (Q, P)
    bias = torch.where(radar_valid[None], bias, torch.tensor(-1e4))  # (Q, P)
    logits = q @ k.transpose(1, 2) + bias[None]  # (H, Q, P)
    w = torch.softmax(torch.maximum(logits, logits.amax(-1, keepdim=True) - 60.0), -1)
    v = (rar.v_proj(radar) * radar_valid[:, None]).reshape(-1, rar.heads, dh).transpose(0, 1)
    return rar.out_proj((w @ v).transpose(0, 1).reshape(q_len, c))  # (Q, C)


@pytest.mark.parametrize("valid_fraction", [0.7, 0.0])  # padded slots; a frame without radar
def test_rar_equals_the_straightforward_reference_with_padding(valid_fraction):
    cfg, rar, a = _setup(alpha=3.0)
    a["radar_valid"] = (
        torch.rand(a["radar_valid"].shape, generator=torch.Generator().manual_seed(5)) < valid_fraction
    )
    with torch.no_grad():
        torch.testing.assert_close(rar(**a), _reference_rar(rar, **a), atol=2e-5, rtol=1e-5)


def test_radar_keys_of_all_layers_equal_each_layers_own_projections():
    from sparc.modules.rar import radar_keys

    cfg, _, a = _setup(alpha=1.0)
    rars = [RangeAdaptiveRadarAttention(cfg).eval() for _ in range(3)]
    with torch.no_grad():
        terms = radar_keys(rars, a["radar"], a["radar_pos"], a["radar_xyz"], a["radar_valid"])
        for rar, t in zip(rars, terms):
            k = rar.k_proj(a["radar"] + a["radar_pos"])  # (P, C)
            v = rar.v_proj(a["radar"]) * a["radar_valid"][:, None]  # (P, C)
            torch.testing.assert_close(t.k.transpose(-3, -2).reshape(k.shape), k)
            torch.testing.assert_close(t.v.transpose(-3, -2).reshape(v.shape), v)


def _with_offsets(rar: RangeAdaptiveRadarAttention) -> RangeAdaptiveRadarAttention:
    """A copy of `rar` with cfg.rar_offsets on and the shared weights copied."""
    cfg = reduced_config("tiny", rar_offsets=True)
    out = RangeAdaptiveRadarAttention(cfg).eval()
    out.load_state_dict(rar.state_dict(), strict=False)
    return out


def test_offsets_start_as_the_paper_rar():
    _, rar, a = _setup(alpha=4.0)
    with torch.no_grad():
        torch.testing.assert_close(_with_offsets(rar)(**a), rar(**a), atol=0, rtol=0)


def test_offsets_are_the_attention_weighted_offsets_of_valid_points():
    _, rar, a = _setup(alpha=4.0)
    keys = radar_keys([rar], a["radar"], a["radar_pos"], a["radar_xyz"], a["radar_valid"])[0]
    with torch.no_grad():
        w = rar.attention_weights(*a.values())  # (H, Q, P)
        got = weighted_offsets(w[None], a["query_xyz"], keys)  # (Q, H * 3)
    rel = a["radar_xyz"][None] - a["query_xyz"][:, None]  # (Q, P, 3)
    wv = w * a["radar_valid"].float()  # (H, Q, P)
    want = torch.einsum("hqp,qpd->qhd", wv, rel).reshape(len(rel), -1) / OFFSET_SCALE  # (Q, H * 3)
    torch.testing.assert_close(got, want, atol=1e-4, rtol=1e-4)


def test_offsets_are_zero_for_a_frame_without_radar():
    _, rar, a = _setup(alpha=4.0)
    a["radar_valid"] = torch.zeros_like(a["radar_valid"])
    keys = radar_keys([rar], a["radar"], a["radar_pos"], a["radar_xyz"], a["radar_valid"])[0]
    with torch.no_grad():
        w = rar.attention_weights(*a.values())[None]  # (1, H, Q, P)
        assert weighted_offsets(w, a["query_xyz"], keys).abs().max() == 0
