import numpy as np
import pytest

from sparc.config import ConfigError, get_config
from sparc.spec import (
    BUCKET_GRAPHS,
    GRAPH_NAMES,
    bucket_config,
    check_radar_buckets,
    default_radar_buckets,
    graph_specs,
    initial_state,
    radar_bucket,
)


@pytest.mark.parametrize("precision", ["fp32", "fp16"])
def test_decoder_consumes_backbone_and_encoder_outputs_with_same_shapes(precision):
    specs = graph_specs(get_config("tiny"), precision)
    dec = {t.name: t for t in specs["fusion_decoder"].inputs}
    for g in ("camera_backbone", "radar_encoder"):
        for t in specs[g].outputs:
            assert dec[t.name] == t


def test_every_state_input_has_exactly_one_replacing_output():
    spec = graph_specs(get_config("base"))["fusion_decoder"]
    pairs = spec.state_pairs()
    assert sorted(a for a, _ in pairs) == sorted(t.name for t in spec.state_inputs)
    outs = {t.name: t for t in spec.outputs}
    ins = {t.name: t for t in spec.inputs}
    assert all(outs[o].shape == ins[i].shape and outs[o].dtype == ins[i].dtype for i, o in pairs)


def test_shapes_follow_config():
    cfg = get_config("large")
    specs = graph_specs(cfg)
    assert specs["camera_backbone"].outputs[0].shape == (6, 256, 32, 88)
    assert specs["radar_encoder"].inputs[0].shape == (cfg.max_radar_points, 7)
    dec = {t.name: t for t in specs["fusion_decoder"].outputs}
    assert dec["boxes"].shape == (300, 9) and dec["labels"].dtype == "int64"


def test_initial_state_is_zero_memory():
    spec = graph_specs(get_config("tiny"))["fusion_decoder"]
    state = initial_state(spec)
    assert set(state) == {t.name for t in spec.state_inputs}
    assert all(not a.any() and a.dtype == np.float32 for a in state.values())


def test_graph_names_are_the_three_stages():
    assert tuple(graph_specs(get_config("tiny"))) == GRAPH_NAMES


def test_default_radar_buckets_step_at_most_1_5x_from_512_below_max_radar_points():
    assert default_radar_buckets(get_config("tiny")) == (256, 512, 768, 1024, 1536)
    assert default_radar_buckets(get_config("truckscenes")) == (256, 512, 768, 1024, 1536, 2048)


def test_radar_buckets_outside_sff_k_to_max_radar_points_are_refused():
    cfg = get_config("tiny")
    assert check_radar_buckets(cfg, [1024, 256, 2048, 256]) == (256, 1024)
    with pytest.raises(ConfigError, match="fewer than max_radar_points=2048"):
        check_radar_buckets(cfg, [4096])
    with pytest.raises(ConfigError, match="sff_k=16"):
        check_radar_buckets(cfg, [8])


def test_a_frame_gets_the_smallest_radar_bucket_that_holds_it():
    assert [radar_bucket(n, (256, 512), 2048) for n in (0, 256, 257, 512, 513)] == [256, 256, 512, 512, 2048]


def test_a_bucket_interface_is_the_full_one_at_the_buckets_slots():
    cfg = get_config("base")
    full, small = graph_specs(cfg), graph_specs(bucket_config(cfg, 512))
    for g in BUCKET_GRAPHS:
        for a, b in zip(full[g].inputs + full[g].outputs, small[g].inputs + small[g].outputs):
            want = tuple(512 if s == cfg.max_radar_points else s for s in a.shape)
            assert (b.name, b.dtype, b.shape) == (a.name, a.dtype, want)
