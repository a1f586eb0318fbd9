"""Perspective aggregation: view selection, masking and the per-frame camera term."""

import math

import pytest
import torch

from sparc.config import reduced_config
from sparc.modules.perspective import PerspectiveAggregation, feature_table

torch.set_num_threads(2)


def _table(feats):
    """The feature table of [N, C, H, W] maps (feature_table reads them column-major, [N, W, H, C])."""
    return feature_table([f.permute(0, 3, 2, 1) for f in feats])


def yawed_cameras(yaws_deg, image_size):
    """ego2img [N, 4, 4] of pinhole cameras at the ego origin, yawed by `yaws_deg` (0 = forward)."""
    h, w = image_size
    f = w / 2.0 / math.tan(math.radians(35.0))
    intr = torch.tensor([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])
    mats = []
    for yaw in yaws_deg:
        c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        rot = torch.tensor([[s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]])  # ego -> cam (right, down, fwd)
        m = torch.eye(4)
        m[:3, :3] = intr @ rot
        mats.append(m)
    return torch.stack(mats)


def _aggregation_setup():
    # Camera 0 looks forward and sees every query; camera 1 looks backward (queries behind it);
    # camera 2 looks left (queries in front of some, but far outside its image).
    names = ("FRONT", "BACK", "LEFT")
    cfg = reduced_config("tiny", num_cams=3, camera_names=names)
    g = torch.Generator().manual_seed(0)
    pa = PerspectiveAggregation(cfg).eval()
    with torch.no_grad():
        pa.offset.bias.uniform_(-1.0, 1.0, generator=g)
        pa.weight.weight.normal_(0.0, 0.1, generator=g)
    q, c = 10, cfg.embed_dims
    ref = torch.stack(
        [
            torch.rand(q, generator=g) * 10 + 10,
            torch.rand(q, generator=g) * 6 - 3,
            torch.rand(q, generator=g) - 0.5,
        ],
        dim=1,
    )
    feats = [torch.randn(3, c, h, w, generator=g) for h, w in cfg.feature_sizes()]
    args = (torch.randn(q, c, generator=g), torch.randn(q, c, generator=g), ref)
    return pa, args, feats, yawed_cameras((0.0, 180.0, 90.0), cfg.image_size)


def test_perspective_aggregation_ignores_views_where_samples_are_not_visible():
    pa, args, feats, ego2img = _aggregation_setup()
    other = [f.clone() for f in feats]
    for f in other:
        f[1:] = torch.randn_like(f[1:]) * 100.0  # only views 1 and 2 change
    with torch.no_grad():
        out, _ = pa(*args, _table(feats), ego2img)
        out_other, _ = pa(*args, _table(other), ego2img)
    assert torch.equal(out, out_other)


def test_perspective_aggregation_reads_the_view_that_sees_the_samples():
    pa, args, feats, ego2img = _aggregation_setup()
    other = [f.clone() for f in feats]
    for f in other:
        f[0] = torch.randn_like(f[0])
    with torch.no_grad():
        out, _ = pa(*args, _table(feats), ego2img)
        out_other, _ = pa(*args, _table(other), ego2img)
    assert not torch.allclose(out, out_other, atol=1e-3)


def test_view_selection_keeps_visible_views_first():
    pa, args, feats, ego2img = _aggregation_setup()
    pts = torch.tensor([[15.0, 0.0, 0.0], [-15.0, 0.0, 0.0], [0.0, 0.0, 30.0]])  # front, back, overhead
    view, uv, visible, _ = pa.select_views(pts, ego2img)
    assert view[0, 0] == 0 and view[1, 0] == 1
    assert visible[:2, 0].all() and not visible[:2, 1:].any() and not visible[2].any()
    torch.testing.assert_close(uv[0, 0], torch.tensor([0.5, 0.5]))


def test_perspective_aggregation_equals_the_rig_without_the_blind_cameras():
    # Masked views take no softmax weight: removing cameras that see none of the samples changes nothing.
    pa, args, feats, ego2img = _aggregation_setup()
    cfg1 = reduced_config("tiny", num_cams=1, camera_names=("FRONT",), max_views_per_point=1)
    pa1 = PerspectiveAggregation(cfg1).eval()
    pa1.load_state_dict(pa.state_dict())
    with torch.no_grad():
        out, _ = pa(*args, _table(feats), ego2img)
        out1, _ = pa1(*args, _table([f[:1] for f in feats]), ego2img[:1])
    torch.testing.assert_close(out, out1, atol=1e-5, rtol=1e-5)


def _overlapping_rig(max_views: int):
    """Three cameras yawed -20, 0 and 20 degrees (70 degree field of view each) and queries 12-20 m
    straight ahead: every sampling point is visible in all three."""
    cfg = reduced_config(
        "tiny", num_cams=3, camera_names=("LEFT", "FRONT", "RIGHT"), max_views_per_point=max_views
    )
    g = torch.Generator().manual_seed(0)
    pa = PerspectiveAggregation(cfg).eval()
    with torch.no_grad():
        pa.offset.bias.uniform_(-1.0, 1.0, generator=g)
    q, c = 6, cfg.embed_dims
    ref = torch.stack(
        [
            torch.rand(q, generator=g) * 8 + 12,
            torch.rand(q, generator=g) * 2 - 1,
            torch.rand(q, generator=g) - 0.5,
        ],
        dim=1,
    )
    feats = [torch.randn(3, c, h, w, generator=g) for h, w in cfg.feature_sizes()]
    args = (
        torch.zeros(q, c),
        torch.zeros(q, c),
        ref,
        _table(feats),
        yawed_cameras((-20.0, 0.0, 20.0), cfg.image_size),
    )
    return pa, args


@pytest.mark.parametrize("max_views", [1, 2, 3])
def test_max_views_per_point_is_the_number_of_views_sampled_per_point(max_views):
    pa, args = _overlapping_rig(max_views)
    pts = args[2]  # the reference points themselves: visible in all three cameras
    view, uv, visible, _ = pa.select_views(pts, args[4])
    assert view.shape == (len(pts), max_views) and uv.shape == (len(pts), max_views, 2)
    assert visible.all()


def test_points_visible_in_three_cameras_count_as_dropped_with_two_views():
    pa, args = _overlapping_rig(2)
    with torch.no_grad():
        _, lost = pa(*args)
    assert lost.dtype == torch.int64 and lost.tolist() == [pa.points] * len(lost)


def test_points_visible_in_three_cameras_count_zero_with_three_views():
    pa, args = _overlapping_rig(3)
    with torch.no_grad():
        _, lost = pa(*args)
    assert lost.tolist() == [0] * len(lost)


def test_view_weights_on_the_per_frame_camera_term_equal_the_weight_head_of_query_plus_camera():
    """The weight head is Linear(query + pos + camera embedding): its camera term is computed once per
    frame and gathered per view, which must equal the Linear of each sample's own sum."""
    cfg = reduced_config("tiny")
    pa = PerspectiveAggregation(cfg).eval()
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in pa.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.1)
    nq, npt, nv, lv = 5, pa.points, pa.views, len(pa.sizes)
    q = torch.randn(nq, cfg.embed_dims, generator=g)
    ego2img = torch.randn(cfg.num_cams, 4, 4, generator=g)
    view = torch.randint(0, cfg.num_cams, (nq, npt, nv), generator=g)
    visible = torch.rand(nq, npt, nv, generator=g) > 0.3
    with torch.no_grad():
        got = pa.view_weights(pa.weight(q), pa.camera_term(ego2img), view, visible)  # (Q, G, P*V*L)
        cam = pa.cam_embed(ego2img[:, :3, :].reshape(-1, 12))  # (N, C)
        full = pa.weight(q[:, None, None] + cam[view])  # (Q, P, V, G*L*P)
        full = full.reshape(nq, npt, nv, pa.groups, lv, npt).diagonal(dim1=1, dim2=5)  # (Q, V, G, L, P)
        logits = full.permute(0, 2, 4, 1, 3).reshape(nq, pa.groups, -1)  # (Q, G, P*V*L)
        mask = visible[:, None, :, :, None].expand(nq, 1, npt, nv, lv).reshape(nq, 1, -1)
        want = torch.nan_to_num(torch.softmax(logits.masked_fill(~mask, float("-inf")), -1))
    torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-5)
