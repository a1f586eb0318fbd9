"""Range-adaptive radar attention: softmax(q k^T / sqrt(d) - alpha * ||p_q - p_k|| / r_max) v."""

import torch
from torch import nn

from sparc.config import reduced_config
from sparc.modules.rar import RangeAdaptiveRadarAttention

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
    assert cfg.rar_alpha_init is None and abs(float(rar.alpha) - cfg.r_max / 2) < 1e-5
    from sparc.modules.rar import range_bias

    bias = range_bias(
        torch.zeros(1, 3), torch.tensor([[0.0, 0, 0], [2.0, 0, 0]]), rar.alpha.detach(), cfg.r_max
    )
    assert abs(float(bias[0, 0] - bias[0, 1]) - 1.0) < 1e-4
