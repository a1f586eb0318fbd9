"""The model owns the stage map: graph name -> the stage module exported as that graph."""

import numpy as np
import pytest
import torch

from sparc.config import reduced_config
from sparc.errors import ModelError
from sparc.model import build_model, with_radar_points
from sparc.reference import TorchReference
from sparc.spec import GRAPH_NAMES


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model(reduced_config("tiny"))


def test_stage_map_is_keyed_by_the_graph_names_in_order(model):
    assert tuple(model.stages) == GRAPH_NAMES


def test_stage_map_holds_the_models_own_modules(model):
    assert [model.stage(g) for g in GRAPH_NAMES] == [model.camera, model.radar, model.decoder]


def test_unknown_stage_is_a_model_error_and_a_key_error(model):
    with pytest.raises(ModelError, match="camera_backbone") as info:
        model.stage("lidar_encoder")
    assert isinstance(info.value, KeyError)


def test_reference_runs_the_stage_the_model_names(model, monkeypatch):
    spec = model.specs["radar_encoder"]
    asked = []

    def stage(graph):
        asked.append(graph)
        return lambda *inputs: torch.ones(spec.outputs[0].shape)

    monkeypatch.setattr(model, "stage", stage)
    arrays = {t.name: np.zeros(t.shape, t.dtype) for t in spec.inputs}
    out = TorchReference(model).run_graph("radar_encoder", arrays)
    assert asked == ["radar_encoder"] and (out["radar_feats"] == 1).all()


def test_with_radar_points_shares_the_weights_at_another_slot_count(model):
    resized = with_radar_points(model, 64)
    assert resized.cfg == model.cfg.replace(max_radar_points=64) and not resized.training
    mine = dict(model.named_parameters())
    assert all(p is mine[n] for n, p in resized.named_parameters())
    assert with_radar_points(model, model.cfg.max_radar_points) is model
