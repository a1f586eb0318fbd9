"""bilinear_bag_sum: grid_sample of each sample's own view, summed per group."""

import torch
import torch.nn.functional as F

from sparc.modules.perspective import feature_table, level_offsets
from sparc.ops import bilinear_bag_sum
from sparc.ops.bilinear_bag_sum import bilinear_corners

torch.set_num_threads(2)


def _grid_sampled(maps: torch.Tensor, uv: torch.Tensor, view: torch.Tensor) -> torch.Tensor:
    """Each (bag, sample) read with grid_sample from its own view's map: [B, S, C]."""
    b, s = view.shape
    grid = (2.0 * uv - 1.0).reshape(1, b * s, 1, 2).expand(maps.shape[0], -1, -1, -1)  # (N, B*S, 1, 2)
    out = F.grid_sample(
        maps, grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )  # (N, C, B*S, 1)
    return out[view.reshape(-1), :, torch.arange(b * s), 0].reshape(b, s, -1)  # (B, S, C)


def test_each_level_equals_grid_sample_of_its_own_view_summed_per_group():
    g = torch.Generator().manual_seed(0)
    sizes, cams, groups = [(7, 9), (4, 5)], 3, 2
    feats = [torch.randn(cams, 6, h, w, generator=g) for h, w in sizes]
    table = feature_table([f.permute(0, 3, 2, 1) for f in feats])  # column-major maps
    offs = level_offsets(cams, sizes)
    uv = torch.rand(40, 5, 2, generator=g) * 1.4 - 0.2  # corners off the map, top and bottom rows too
    view = torch.randint(0, cams, (40, 5), generator=g)
    weights = torch.rand(40, groups, 5, generator=g)
    for level, (h, w) in enumerate(sizes):
        got = bilinear_bag_sum(table, uv, view, weights, offs[level], h, w, cams)  # (40, 6)
        sampled = _grid_sampled(feats[level], uv, view).reshape(40, 5, groups, 3)  # (B, S, G, D)
        want = torch.einsum("bgs,bsgd->bgd", weights, sampled).reshape(40, 6)
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


def test_corners_far_outside_the_map_weigh_zero():
    uv = torch.tensor([[-1.0, -1.0], [1e6, 0.5], [0.5, -1e6]])
    _, w = bilinear_corners(uv, torch.zeros(3, dtype=torch.int64), (4, 5), 0)
    assert torch.equal(w, torch.zeros(3, 4))
