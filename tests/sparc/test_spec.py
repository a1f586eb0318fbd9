import numpy as np
import pytest

from sparc.config import get_config
from sparc.spec import GRAPH_NAMES, graph_specs, initial_state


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
