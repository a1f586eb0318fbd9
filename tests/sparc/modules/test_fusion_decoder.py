"""The fusion decoder graph against its interface (sparc.spec) and its temporal-state contract."""

import inspect
import math

import numpy as np
import pytest
import torch

from sparc.config import PRESETS, reduced_config
from sparc.modules.fusion_decoder import FusionDecoder
from sparc.modules.memory import MemoryState, propagate
from sparc.spec import fusion_decoder_spec, initial_state

torch.set_num_threads(2)

MEMORY_INPUTS = ("mem_embed", "mem_ref", "mem_vel", "mem_age", "mem_pose")  # MemoryState's fields, in order


def ring_cameras(n: int, image_size) -> torch.Tensor:
    """ego2img [n, 4, 4]: pinhole cameras 1.5 m above the origin, yawed evenly."""
    h, w = image_size
    intr = torch.tensor([[w / 2.0, 0.0, w / 2.0], [0.0, w / 2.0, h / 2.0], [0.0, 0.0, 1.0]])
    mats = []
    for i in range(n):
        c, s = math.cos(2 * math.pi * i / n), math.sin(2 * math.pi * i / n)
        m = torch.eye(4)
        m[:3, :3] = intr @ torch.tensor([[s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]])
        m[:3, 3] = intr @ torch.tensor([0.0, 1.5, 0.0])  # camera 1.5 m up: y_cam (down) += 1.5
        mats.append(m)
    return torch.stack(mats)


def frame_inputs(cfg, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random spec-named inputs of one frame, with an initial (zero) memory state."""
    g = torch.Generator().manual_seed(seed)
    spec = fusion_decoder_spec(cfg)
    x = {t.name: torch.randn(t.shape, generator=g) for t in spec.inputs if t.dtype == "float32"}
    x.update({k: torch.from_numpy(v) for k, v in initial_state(spec).items()})
    p = cfg.max_radar_points
    x["radar_points"] = torch.randn(p, 7, generator=g) * torch.tensor([20.0, 20.0, 1.0, 1, 3, 3, 0.1])
    x["radar_valid"] = torch.rand(p, generator=g) < 0.7
    x["radar_points"][~x["radar_valid"]] = 0.0
    x["ego2img"] = ring_cameras(cfg.num_cams, cfg.image_size)
    x["ego_delta"], x["dt"], x["prev_exists"] = torch.eye(4), torch.tensor([0.5]), torch.tensor([1.0])
    return x


def run(model, spec, x):
    with torch.no_grad():
        return dict(zip(spec.output_names, model(*(x[n] for n in spec.input_names))))


def test_forward_takes_the_spec_inputs_in_spec_order():
    params = list(inspect.signature(FusionDecoder.forward).parameters)[1:]
    assert params == fusion_decoder_spec(reduced_config("tiny")).input_names


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_outputs_match_the_spec_for_reduced_configs_of_every_preset(preset):
    cfg = reduced_config(preset, num_decoder_layers=2)
    spec = fusion_decoder_spec(cfg)
    torch.manual_seed(0)
    out = run(FusionDecoder(cfg).eval(), spec, frame_inputs(cfg))
    for t in spec.outputs:
        assert tuple(out[t.name].shape) == t.shape, t.name
        assert str(out[t.name].dtype).removeprefix("torch.") == t.dtype, t.name
        if t.dtype == "float32":
            assert torch.isfinite(out[t.name]).all(), t.name


def _state_after_a_frame(model, spec, cfg, seed):
    """A non-trivial memory state: the outputs of one frame, perturbed by seed."""
    x = frame_inputs(cfg, seed)
    out = run(model, spec, x)
    g = torch.Generator().manual_seed(seed)
    return {
        n: out[f"new_{n}"] + 0.1 * torch.randn(out[f"new_{n}"].shape, generator=g)
        for n in ("mem_embed", "mem_ref", "mem_vel", "mem_age")
    } | {"mem_pose": out["new_mem_pose"]}


def test_outputs_do_not_depend_on_the_previous_state_when_prev_exists_is_zero():
    cfg = reduced_config("tiny", num_decoder_layers=2)
    spec = fusion_decoder_spec(cfg)
    torch.manual_seed(0)
    model = FusionDecoder(cfg).eval()
    states = [_state_after_a_frame(model, spec, cfg, seed) for seed in (1, 2)]
    x = frame_inputs(cfg, seed=3)
    for prev_exists, same in ((0.0, True), (1.0, False)):
        x["prev_exists"] = torch.tensor([prev_exists])
        a, b = (run(model, spec, {**x, **s}) for s in states)
        equal = all(torch.equal(a[n], b[n]) for n in spec.output_names)
        assert equal == same, f"prev_exists={prev_exists}"


def test_memory_keeps_pushed_queries_and_ages_them_over_frames():
    cfg = reduced_config("tiny", num_decoder_layers=1, memory_len=64)
    spec = fusion_decoder_spec(cfg)
    torch.manual_seed(0)
    model = FusionDecoder(cfg).eval()
    x = frame_inputs(cfg)
    k = cfg.num_propagated
    for _ in range(3):
        out = run(model, spec, x)
        for n in ("mem_embed", "mem_ref", "mem_vel", "mem_age", "mem_pose"):
            x[n] = out[f"new_{n}"]
    # entries of the last three frames: ages 0, dt, 2 dt; the never-filled tail stays zero
    ages = x["mem_age"][:, 0].numpy()
    np.testing.assert_allclose(ages[: 3 * k], np.repeat([0.0, 0.5, 1.0], k), atol=1e-6)
    assert (x["mem_pose"][3 * k :] == 0).all()


def forward_cameras(yaws_deg, image_size) -> torch.Tensor:
    """ego2img [n, 4, 4]: pinhole cameras with a 70 degree field of view at the origin, yawed by yaws_deg."""
    h, w = image_size
    f = w / 2.0 / math.tan(math.radians(35.0))
    intr = torch.tensor([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])
    mats = []
    for yaw in yaws_deg:
        c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        m = torch.eye(4)
        m[:3, :3] = intr @ torch.tensor([[s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]])  # ego -> cam
        mats.append(m)
    return torch.stack(mats)


def _views_dropped_on_overlapping_rig(max_views: int) -> int:
    """views_dropped of a frame on three cameras yawed -20, 0, 20 degrees (a forward cone seen by all
    three), the same weights whatever max_views (the field adds no parameters)."""
    cfg = reduced_config("tiny", num_cams=3, camera_names=("L", "F", "R"), max_views_per_point=max_views)
    spec = fusion_decoder_spec(cfg)
    torch.manual_seed(0)
    model = FusionDecoder(cfg).eval()
    x = frame_inputs(cfg)
    x["ego2img"] = forward_cameras((-20.0, 0.0, 20.0), cfg.image_size)
    return int(run(model, spec, x)["views_dropped"].item())


def test_views_dropped_counts_points_a_third_visible_view_was_dropped_for():
    assert _views_dropped_on_overlapping_rig(2) > 0


def test_views_dropped_is_zero_when_every_visible_view_is_sampled():
    assert _views_dropped_on_overlapping_rig(3) == 0


def test_views_dropped_is_zero_on_the_nuscenes_like_generated_rig():
    from sparc.export.frames import recording_frames

    cfg = reduced_config("tiny")
    frames, _ = recording_frames(cfg, None, num_frames=1)
    spec = fusion_decoder_spec(cfg)
    torch.manual_seed(0)
    model = FusionDecoder(cfg).eval()
    x = frame_inputs(cfg)
    x.update({k: torch.from_numpy(frames[0][k]) for k in ("ego2img", "radar_points", "radar_valid")})
    assert cfg.num_cams == 6 and int(run(model, spec, x)["views_dropped"].item()) == 0


def _reference_layer(layer, query, query_pos, ref_xyz, ctx):
    """One decoder layer recomputing every per-frame term itself (the layer before they were hoisted)."""
    rar = layer.rar(query, query_pos, ref_xyz, ctx.radar, ctx.radar_pos, ctx.radar_xyz, ctx.radar_valid)
    x = layer.norms[0](query + rar)
    sampled, lost = layer.perspective(x, query_pos, ref_xyz, ctx.table, ctx.ego2img)
    x = layer.norms[1](x + sampled)
    key, key_pos = torch.cat([x, ctx.mem_key]), torch.cat([query_pos, ctx.mem_key_pos])  # (Q + K, C)
    x = layer.norms[2](x + layer.lsa(x, query_pos, key, key_pos, ctx.nbr_idx, ctx.nbr_valid))
    return layer.norms[3](x + layer.ffn(x)), lost


def _perturbed_decoder(cfg, seed: int = 0) -> FusionDecoder:
    """A decoder whose zero-initialised weights (MLN gamma/beta, perspective heads) are not zero."""
    torch.manual_seed(seed)
    model = FusionDecoder(cfg).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return model


def _prepared(model, x):
    """(query, ref, pos_cond, valid, ctx) of `x` as FusionDecoder.forward prepares them."""
    feats = model.sff(
        [x["img_feats_s16"], x["img_feats_s32"]],
        x["radar_feats"],
        x["radar_points"],
        x["radar_valid"],
        x["ego2img"],
    )
    mem = propagate(MemoryState(*(x[n] for n in MEMORY_INPUTS)), x["ego_delta"], x["dt"], x["prev_exists"])
    return model._prepare(feats, x["radar_feats"], x["radar_points"], x["radar_valid"], x["ego2img"], mem)


def test_each_layer_on_its_hoisted_terms_equals_the_layer_recomputing_them():
    cfg = reduced_config("tiny", num_decoder_layers=2)
    model, x = _perturbed_decoder(cfg), frame_inputs(cfg)
    with torch.no_grad():
        query, ref, pos_cond, _, ctx = _prepared(model, x)
        for layer, terms in zip(model.layers, ctx.layers):
            pos, xyz = model._position(ref, pos_cond), model.head.coder.denormalise(ref)
            got, want = layer(query, pos, xyz, ctx, terms), _reference_layer(layer, query, pos, xyz, ctx)
            torch.testing.assert_close(got[0], want[0], atol=2e-5, rtol=1e-5)
            assert torch.equal(got[1], want[1])
            query = got[0]


def test_learned_queries_rows_equal_their_row_by_row_conditioning():
    cfg = reduced_config("tiny")
    model, x = _perturbed_decoder(cfg), frame_inputs(cfg)
    mem = MemoryState(*(x[n] + torch.randn_like(x[n]) for n in MEMORY_INPUTS))
    nq, t = cfg.num_queries, model.temporal
    with torch.no_grad():
        content, _, _, _, cond = model._queries_and_memory(mem)
        code = t.codes(mem, nq)  # (Nq + M, 180): every learned query's code spelled out
        want = t.content(torch.zeros(nq, cfg.embed_dims), mem, code)
        torch.testing.assert_close(content, want, atol=1e-6, rtol=1e-5)
        for got_c, want_c in zip(cond, t.pos_condition(mem, nq, code)):
            torch.testing.assert_close(got_c, want_c, atol=1e-6, rtol=1e-5)
