"""The radar encoder graph (reduced PTv3 U-Net and Tiny's neighbour aggregation) and its static parts."""

import pytest
import torch

from sparc.config import PRESETS, reduced_config
from sparc.modules.ptv3 import Block, PointLevel
from sparc.modules.radar_encoder import RadarEncoder, RadarInputError
from sparc.modules.serialization import pool_cells, serialize

torch.set_num_threads(2)

P = 128  # two attention patches of 64


def encoder(name: str, **overrides) -> RadarEncoder:
    torch.manual_seed(0)
    return RadarEncoder(reduced_config(name, max_radar_points=P, **overrides)).eval()


def radar_points(n_valid: int, seed: int = 0, p: int = P):
    """Distinct random points in the nuScenes range, n_valid of them valid, slots shuffled."""
    g = torch.Generator().manual_seed(seed)
    pts = torch.zeros(p, 7)
    pts[:, :2] = (torch.rand(p, 2, generator=g) - 0.5) * 60.0
    pts[:, 2] = torch.rand(p, generator=g) * 4.0 - 2.0
    pts[:, 3] = torch.randn(p, generator=g) * 8.0 + 5.0
    pts[:, 4:6] = torch.randn(p, 2, generator=g) * 5.0
    pts[:, 6] = torch.rand(p, generator=g) * 0.5
    valid = torch.zeros(p, dtype=torch.bool)
    valid[:n_valid] = True
    valid = valid[torch.randperm(p, generator=g)]
    return torch.where(valid[:, None], pts, torch.zeros_like(pts)), valid


def run(model: RadarEncoder, pts: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return model(pts, valid)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_output_shape_for_every_preset(name):
    model = RadarEncoder(reduced_config(name, max_radar_points=32)).eval()
    out = run(model, *radar_points(20, p=32))
    assert out.shape == (32, model.out_channels) and out.dtype == torch.float32


@pytest.mark.parametrize("name", ["tiny", "base", "large"])
def test_outputs_permute_with_the_input_points(name):
    model = encoder(name)
    pts, valid = radar_points(90, seed=1)
    perm = torch.randperm(P, generator=torch.Generator().manual_seed(2))
    out = run(model, pts, valid)
    out_perm = run(model, pts[perm], valid[perm])
    torch.testing.assert_close(out_perm, out[perm], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", ["tiny", "base"])
def test_padded_slot_values_do_not_change_outputs(name):
    model = encoder(name)
    pts, valid = radar_points(70, seed=3)
    junk = pts.clone()
    junk[~valid] = torch.randn(int((~valid).sum()), 7) * 100.0
    junk[torch.nonzero(~valid)[:3, 0]] = float("nan")
    assert torch.equal(run(model, junk, valid), run(model, pts, valid))


@pytest.mark.parametrize("name", ["tiny", "small"])
def test_padded_slots_output_exactly_zero(name):
    model = encoder(name)
    pts, valid = radar_points(50, seed=4)
    out = run(model, pts, valid)
    assert torch.all(out[~valid] == 0.0)
    assert out[valid].abs().sum(dim=1).min() > 0.0


@pytest.mark.parametrize("name", ["tiny", "large"])
def test_all_invalid_output_is_finite_zero(name):
    model = encoder(name)
    pts, _ = radar_points(0, seed=5)
    out = run(model, pts, torch.zeros(P, dtype=torch.bool))
    assert torch.all(out == 0.0)


def test_eval_forward_is_deterministic_despite_order_shuffle():
    model = encoder("base")
    assert model.body.r.shuffle_orders
    pts, valid = radar_points(100, seed=6)
    assert torch.equal(run(model, pts, valid), run(model, pts, valid))


def test_pool_cells_picks_one_valid_representative_per_parent_cell():
    g = torch.Generator().manual_seed(7)
    grid = torch.randint(0, 8, (300, 3), generator=g)  # many points share parent cells
    valid = torch.rand(300, generator=g) < 0.7
    parent, rep, coarse_valid = pool_cells(grid, valid, 3)
    cells = {tuple(c) for c in parent[valid].tolist()}
    assert int(coarse_valid.sum()) == len(cells)
    assert torch.all(coarse_valid[rep[valid]])  # every valid point maps to a representative ...
    assert torch.equal(parent[rep[valid]], parent[valid])  # ... of its own parent cell
    assert torch.equal(rep[~valid], torch.arange(300)[~valid])


def test_block_output_at_valid_slots_ignores_invalid_slot_features():
    cfg = reduced_config("base", max_radar_points=P)
    torch.manual_seed(0)
    block = Block(64, 2, 64, cfg.radar, 0.0, order_index=2).eval()  # Hilbert order
    pts, valid = radar_points(80, seed=8)
    grid = torch.div(pts[:, :3] + 60.0, 0.5, rounding_mode="floor").to(torch.int64)
    orders = [serialize(grid, valid, 8, o) for o in ["z", "z-trans", "hilbert", "hilbert-trans"]]
    perm = torch.stack([a for a, _ in orders]).to(torch.int32)  # (O, P)
    inverse = torch.stack([b for _, b in orders]).to(torch.int32)
    level = PointLevel(pts[:, :3], valid, perm, inverse, [0, 1, 2, 3], 16)
    x = torch.randn(P, 64)
    x_junk = torch.where(valid[:, None], x, torch.randn(P, 64) * 50.0)
    with torch.no_grad():
        a, b = block(x, level), block(x_junk, level)
    torch.testing.assert_close(a[valid], b[valid], rtol=1e-5, atol=1e-5)


def test_wrong_point_count_raises_radar_input_error():
    model = encoder("tiny")
    with pytest.raises(RadarInputError, match="max_radar_points"):
        model(torch.zeros(P + 1, 7), torch.zeros(P + 1, dtype=torch.bool))


@pytest.mark.parametrize("name", ["tiny", "small"])
def test_every_parameter_gets_a_finite_gradient_in_training(name):
    model = encoder(name).train()  # drop path and order shuffling active
    pts, valid = radar_points(90, seed=9)
    model(pts, valid).square().sum().backward()
    for pname, param in model.named_parameters():
        assert param.grad is not None and torch.isfinite(param.grad).all(), pname
        assert param.grad.abs().sum() > 0, pname
