"""Space-filling-curve codes and point orders of the radar encoder's serialization."""

import itertools

import pytest
import torch

from sparc.config import ConfigError, get_config, reduced_config
from sparc.modules.serialization import (
    bit_depth,
    encode,
    grid_cells,
    grid_coords,
    hilbert_code,
    serialize,
)

torch.set_num_threads(2)


def brute_force_interleave(x: int, y: int, z: int, depth: int) -> int:
    """Bit i of x -> 3i+2, of y -> 3i+1, of z -> 3i, one bit at a time."""
    code = 0
    for i in range(depth):
        code |= ((x >> i) & 1) << (3 * i + 2) | ((y >> i) & 1) << (3 * i + 1) | ((z >> i) & 1) << (3 * i)
    return code


def full_grid(depth: int) -> torch.Tensor:
    n = 1 << depth
    return torch.tensor(list(itertools.product(range(n), repeat=3)), dtype=torch.int64)  # (n^3, 3)


@pytest.mark.parametrize("depth", [3, 11, 16])
def test_z_codes_equal_brute_force_interleave(depth):
    grid = torch.randint(0, 1 << depth, (200, 3), generator=torch.Generator().manual_seed(depth))
    z = encode(grid, depth, "z").tolist()
    zt = encode(grid, depth, "z-trans").tolist()
    for (x, y, w), cz, czt in zip(grid.tolist(), z, zt):
        assert cz == brute_force_interleave(x, y, w, depth)
        assert czt == brute_force_interleave(y, x, w, depth)


@pytest.mark.parametrize("depth", [1, 2, 3])
def test_hilbert_codes_are_a_bijection_on_a_full_grid(depth):
    codes = hilbert_code(full_grid(depth), depth)
    assert sorted(codes.tolist()) == list(range(1 << (3 * depth)))


@pytest.mark.parametrize("order", ["hilbert", "hilbert-trans"])
@pytest.mark.parametrize("depth", [2, 3, 4])
def test_consecutive_hilbert_codes_are_grid_neighbours(order, depth):
    grid = full_grid(depth)
    path = grid[torch.argsort(encode(grid, depth, order))]  # (n^3, 3) cells along the curve
    steps = (path[1:] - path[:-1]).abs().sum(dim=1)
    assert torch.all(steps == 1)


def test_bit_depth_covers_the_config_range():
    # nuScenes: 102.4 m / 0.05 m = 2048 cells in x/y (11 bits), 160 in z.
    assert grid_cells(get_config("base")) == (2048, 2048, 160)
    assert bit_depth(get_config("base")) == 11
    assert bit_depth(get_config("truckscenes")) == 13  # 304.8 m / 0.05 m = 6096 cells


def test_too_fine_grid_raises_config_error():
    with pytest.raises(ConfigError, match="grid_size"):
        bit_depth(get_config("base", radar=dict(grid_size=0.001)))


def test_grid_coords_clamp_points_outside_the_range():
    cfg = reduced_config("base")
    pcr_min = torch.tensor(cfg.point_cloud_range[:3])
    xyz = torch.tensor([[-60.0, 0.0, -9.0], [60.0, 51.2, 9.0], [-51.2, -51.175, -5.0]])
    g = grid_coords(xyz, pcr_min, cfg.radar.grid_size, grid_cells(cfg))
    assert g.tolist() == [[0, 1024, 0], [2047, 2047, 159], [0, 0, 0]]


@pytest.mark.parametrize("order", ["z", "z-trans", "hilbert", "hilbert-trans"])
def test_serialize_puts_valid_points_first_in_code_order(order):
    gen = torch.Generator().manual_seed(1)
    grid = torch.randint(0, 32, (100, 3), generator=gen)
    valid = torch.rand(100, generator=gen) < 0.6
    perm, inverse = serialize(grid, valid, 5, order)
    n = int(valid.sum())
    assert valid[perm[:n]].all() and not valid[perm[n:]].any()
    codes = encode(grid, 5, order)[perm[:n]]
    assert torch.all(codes[1:] >= codes[:-1])
    assert torch.equal(inverse[perm], torch.arange(100))
