"""Sparse Frustum Fusion and the shared point projection."""

import math

import numpy as np
import pytest
import torch

from sparc.config import reduced_config
from sparc.modules.projection import project_points
from sparc.modules.sff import SFFShapeError, SparseFrustumFusion, column_neighbours, usable_points

torch.set_num_threads(2)


def ring_cameras(n: int, image_size: tuple[int, int]) -> torch.Tensor:
    """ego2img [n, 4, 4] of n pinhole cameras at the origin, yawed evenly (ego: x fwd, y left, z up)."""
    h, w = image_size
    intr = torch.tensor([[w / 2.0, 0.0, w / 2.0], [0.0, w / 2.0, h / 2.0], [0.0, 0.0, 1.0]])
    mats = []
    for i in range(n):
        c, s = math.cos(2 * math.pi * i / n), math.sin(2 * math.pi * i / n)
        rot = torch.tensor([[s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]])  # ego -> cam (x right, y down)
        m = torch.eye(4)
        m[:3, :3] = intr @ rot
        mats.append(m)
    return torch.stack(mats)  # (n, 4, 4)


def sff_inputs(cfg, seed: int = 0, valid_frac: float = 0.7):
    g = torch.Generator().manual_seed(seed)
    n, p = cfg.num_cams, cfg.max_radar_points
    feats = [torch.randn(n, cfg.embed_dims, h, w, generator=g) for h, w in cfg.feature_sizes()]
    radar_feats = torch.randn(p, cfg.radar.out_channels, generator=g)
    points = torch.zeros(p, 7)
    points[:, :3] = torch.randn(p, 3, generator=g) * torch.tensor([20.0, 20.0, 1.0])
    points[:, 3:] = torch.randn(p, 4, generator=g)
    valid = torch.rand(p, generator=g) < valid_frac
    return feats, radar_feats, points, valid, ring_cameras(n, cfg.image_size)


def run_sff(model, inputs):
    """The fused maps back in the inputs' [N, C, H, W] (SFF returns them column-major)."""
    with torch.no_grad():
        return [m.permute(0, 3, 2, 1) for m in model(*inputs)]


@pytest.fixture(scope="module")
def cfg():
    return reduced_config("tiny", embed_dims=32, sff_heads=4, sff_k=8)


@pytest.fixture(scope="module")
def model(cfg):
    torch.manual_seed(0)
    return SparseFrustumFusion(cfg).eval()


def test_project_points_matches_hand_computation():
    # Camera 0 at the origin looking along ego x; camera 1 the same, shifted 1 m back along ego x.
    intr = torch.tensor(
        [[100.0, 0.0, 50.0, 0.0], [0.0, 100.0, 25.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )
    ego2cam = torch.tensor(
        [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )
    shift = torch.eye(4)
    shift[0, 3] = 1.0  # camera 1 sits at x = -1, so points are 1 m deeper
    ego2img = torch.stack([intr @ ego2cam, intr @ ego2cam @ shift])
    points = torch.tensor([[10.0, 2.0, 1.0], [-5.0, 0.0, 0.0]])
    uv, depth, in_front = project_points(points, ego2img, (50, 100))
    # cam coords of (10, 2, 1): (-2, -1, 10) -> u = 100 * -2 / 10 + 50 = 30, v = 100 * -1 / 10 + 25 = 15
    torch.testing.assert_close(uv[0, 0], torch.tensor([30.0, 15.0]))
    torch.testing.assert_close(uv[1, 0], torch.tensor([50.0 - 200.0 / 11.0, 25.0 - 100.0 / 11.0]))
    torch.testing.assert_close(depth, torch.tensor([[10.0, -5.0], [11.0, -4.0]]))
    assert in_front.tolist() == [[True, False], [True, False]]


def expected_usable(u, depth, valid, image_width):
    """Brute force: a real point, in front of the camera, u inside the image width. [N, P] numpy bool."""
    u, depth = u.numpy(), depth.numpy()
    return valid.numpy()[None, :] & (depth > 1e-5) & (u >= 0) & (u < image_width)


def test_column_selection_equals_brute_force_k_nearest(cfg):
    _, _, points, valid, ego2img = sff_inputs(cfg, seed=1)
    uv, depth, in_front = project_points(points[:, :3], ego2img, cfg.image_size)
    u = uv[..., 0]
    usable = usable_points(u, in_front, valid, cfg.image_size[1])
    brute = expected_usable(u, depth, valid, cfg.image_size[1])
    for stride, (_, w) in zip(cfg.fpn_strides, cfg.feature_sizes()):
        idx, sel_valid = column_neighbours(u, usable, w, stride, cfg.sff_k)
        for n in range(cfg.num_cams):
            ok = brute[n]
            for c in range(w):
                d = np.abs(u[n].numpy() - (c + 0.5) * stride)
                d[~ok] = np.inf
                want = np.argsort(d, kind="stable")[: min(cfg.sff_k, ok.sum())]
                got = idx[n, c][sel_valid[n, c]].numpy()
                np.testing.assert_allclose(np.sort(d[got]), np.sort(d[want]), rtol=1e-6)


def test_unusable_points_are_never_selected(cfg):
    _, _, points, valid, ego2img = sff_inputs(cfg, seed=2)
    uv, depth, in_front = project_points(points[:, :3], ego2img, cfg.image_size)
    u = uv[..., 0]
    usable = usable_points(u, in_front, valid, cfg.image_size[1])
    brute = torch.from_numpy(expected_usable(u, depth, valid, cfg.image_size[1]))
    outside = valid[None, :] & in_front & ~brute
    assert outside.any() and (~in_front).any() and (~valid).any()
    for stride, (_, w) in zip(cfg.fpn_strides, cfg.feature_sizes()):
        idx, sel_valid = column_neighbours(u, usable, w, stride, cfg.sff_k)
        picked = torch.gather(brute, 1, idx.reshape(cfg.num_cams, -1)).reshape(idx.shape)  # (N, W, K)
        assert not (sel_valid & ~picked).any()


def test_invalid_points_do_not_change_output(cfg, model):
    # Few valid points: views have fewer than K, so columns also select (masked) invalid slots.
    feats, radar_feats, points, valid, ego2img = sff_inputs(cfg, seed=3, valid_frac=0.05)
    base = run_sff(model, (feats, radar_feats, points, valid, ego2img))
    feats2 = radar_feats.clone()
    points2 = points.clone()
    assert not torch.equal(base[0], feats[0])  # some view does have usable points
    feats2[~valid] = float("nan")
    points2[~valid, :3] = torch.randn(int((~valid).sum()), 3) * 5.0
    out = run_sff(model, (feats, feats2, points2, valid, ego2img))
    for a, b in zip(base, out):
        assert torch.equal(a, b)


def test_points_behind_the_cameras_do_not_change_output(cfg, model):
    # Few valid points, so columns also hold unselected slots, which may point at behind points.
    feats, radar_feats, points, valid, ego2img = sff_inputs(cfg, seed=4, valid_frac=0.1)
    ego2img = ego2img[:1].expand_as(ego2img).clone()  # every view looks along ego x
    behind = points[:, 0] < 0
    points[:5, :3] = torch.tensor([0.0, 0.0, 0.5])  # the optical centre: depth 0, u = 0 inside the image
    valid[:5] = True
    behind[:5] = True
    base = run_sff(model, (feats, radar_feats, points, valid, ego2img))
    assert not torch.equal(base[0], feats[0])  # the points in front do fuse
    radar2 = radar_feats.clone()
    radar2[behind] = 1e3
    points2 = points.clone()
    points2[behind, 2] = torch.linspace(-3.0, 3.0, int(behind.sum()))  # new heights
    points2[5:, 0] = torch.where(behind[5:], points[5:, 0] * 2.0, points[5:, 0])  # further behind
    out = run_sff(model, (feats, radar2, points2, valid, ego2img))
    for a, b in zip(base, out):
        assert torch.equal(a, b)


def test_unselected_slots_ignore_non_finite_geometry(cfg, model):
    # Three points in front, all others behind: every unselected key slot points at a behind point.
    feats, radar_feats, points, valid, ego2img = sff_inputs(cfg, seed=9)
    ego2img = ego2img[:1].expand_as(ego2img).clone()  # every view looks along ego x
    valid[:] = True
    points[:, 0] = -5.0 - points[:, 0].abs()
    points[:3, :3] = torch.tensor([[10.0, 0.0, 0.0], [20.0, 3.0, 0.0], [15.0, -4.0, 1.0]])
    base = run_sff(model, (feats, radar_feats, points, valid, ego2img))
    points2 = points.clone()
    points2[3:, 0] *= 1e36  # projects to u = -inf
    out = run_sff(model, (feats, radar_feats, points2, valid, ego2img))
    for a, b, f in zip(base, out, feats):
        assert torch.equal(a, b) and not torch.equal(a, f)


@pytest.mark.parametrize(
    "name,overrides",
    [
        ("tiny", dict(embed_dims=32, sff_heads=4, sff_k=8)),
        ("small", dict(embed_dims=64, sff_heads=8, sff_k=16, image_size=(64, 128))),
        ("truckscenes", dict(embed_dims=16, sff_heads=2, sff_k=4, max_radar_points=64)),
    ],
)
def test_output_shapes_equal_input_shapes(name, overrides):
    cfg = reduced_config(name, **overrides)
    inputs = sff_inputs(cfg, seed=5)
    out = run_sff(SparseFrustumFusion(cfg).eval(), inputs)
    assert [tuple(o.shape) for o in out] == [tuple(f.shape) for f in inputs[0]]
    assert [tuple(o.shape[2:]) for o in out] == cfg.feature_sizes()


def test_no_valid_radar_point_leaves_features_exactly_unchanged(cfg, model):
    feats, radar_feats, points, valid, ego2img = sff_inputs(cfg, seed=6)
    out = run_sff(model, (feats, radar_feats, points, torch.zeros_like(valid), ego2img))
    for a, b in zip(out, feats):
        assert torch.equal(a, b)


def test_only_views_with_usable_points_change(cfg, model):
    feats, radar_feats, points, valid, ego2img = sff_inputs(cfg, seed=7)
    ego2img = ego2img.clone()
    ego2img[1:] = ego2img[0] @ torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))  # views 1.. look backwards
    points[:, 0] = points[:, 0].abs() + 1.0  # every point ahead of view 0, behind views 1..
    out = run_sff(model, (feats, radar_feats, points, valid, ego2img))
    for a, b in zip(out, feats):
        assert not torch.equal(a[0], b[0])
        assert torch.equal(a[1:], b[1:])


def test_padding_key_slots_carry_no_weight(cfg, model):
    # Every view has fewer usable points than K, so raising K only adds masked slots.
    inputs = sff_inputs(cfg, seed=8, valid_frac=0.03)
    _, _, points, valid, ego2img = inputs
    uv, _, in_front = project_points(points[:, :3], ego2img, cfg.image_size)
    counts = usable_points(uv[..., 0], in_front, valid, cfg.image_size[1]).sum(1)
    assert counts.max() < cfg.sff_k and counts.max() > 0
    wider = SparseFrustumFusion(cfg.replace(sff_k=2 * cfg.sff_k)).eval()
    wider.load_state_dict(model.state_dict())
    for a, b in zip(run_sff(model, inputs), run_sff(wider, inputs)):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_feature_map_of_the_wrong_size_is_rejected(cfg, model):
    feats, radar_feats, points, valid, ego2img = sff_inputs(cfg, seed=10)
    with pytest.raises(SFFShapeError, match=r"feats\[1\]"):
        model([feats[0], feats[1][..., :-1]], radar_feats, points, valid, ego2img)
