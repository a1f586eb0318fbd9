import numpy as np
import pytest
import torch

from sparc.config import reduced_config
from sparc.model import build_model
from sparc.reference import TorchReference
from sparc.synth.frames import random_frame


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(0)
    cfg = reduced_config("tiny")
    return cfg, build_model(cfg), random_frame(cfg, radar_points=100)


def test_run_frame_returns_every_spec_output_with_its_dtype(setup):
    cfg, model, frame = setup
    ref = TorchReference(model)
    outs, state = ref.run_frame(frame)
    for spec in ref.specs.values():
        for t in spec.outputs:
            assert outs[t.name].shape == t.shape and outs[t.name].dtype == np.dtype(t.dtype)
    assert set(state) == {t.name for t in ref.specs["fusion_decoder"].state_inputs}


def test_run_frame_equals_the_model_forward(setup):
    cfg, model, frame = setup
    outs, state = TorchReference(model).run_frame(frame)
    with torch.no_grad():
        dets, new_state = model({k: torch.from_numpy(v) for k, v in frame.items()}, model.initial_state())
    np.testing.assert_array_equal(outs["boxes"], dets["boxes"].numpy())
    np.testing.assert_array_equal(state["mem_embed"], new_state["mem_embed"].numpy())


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_reduced_precision_stays_close_to_fp32(setup, dtype):
    cfg, model, frame = setup
    f32 = TorchReference(model).run_graph("camera_backbone", frame)["img_feats_s16"]
    low = TorchReference(model, dtype=dtype).run_graph("camera_backbone", frame)["img_feats_s16"]
    assert low.dtype == np.float32 and not np.array_equal(low, f32)
    cos = (low * f32).sum() / np.linalg.norm(low) / np.linalg.norm(f32)
    assert cos > 0.99
