"""Radar encoders of the PTv3 variants (small, base: serialized patch attention): export parity in
FP32 and FP16 on consecutive synthetic frames (tiny's neighbour encoder is covered end to end)."""

import numpy as np
import onnx
import pytest
import torch

from sparc.config import reduced_config
from sparc.export.fp16 import Case, choose_fp32_nodes
from sparc.export.graphs import export_graph
from sparc.export.precision import convert_to_fp16
from sparc.export.validate import ort_runner, tolerance_for
from sparc.model import build_model
from sparc.spec import graph_specs
from sparc.synth.frames import synthetic_frames

torch.set_num_threads(2)


@pytest.fixture(scope="module", params=["base"])
def radar(request, tmp_path_factory):
    torch.manual_seed(0)
    cfg = reduced_config(request.param, num_decoder_layers=1)
    model = build_model(cfg)
    spec = graph_specs(cfg)["radar_encoder"]
    onnx_model = export_graph(model.radar, spec)
    frames = synthetic_frames(cfg, 3)
    with torch.no_grad():
        ref = [
            model.radar(torch.from_numpy(f["radar_points"]), torch.from_numpy(f["radar_valid"])).numpy()
            for f in frames
        ]
    return cfg, onnx_model, frames, ref, tmp_path_factory.mktemp(request.param)


def _feeds(cfg, frame) -> dict:
    """The radar encoder's inputs by spec name (points, validity and the int32 serialization indices)."""
    return {n: frame[n] for n in graph_specs(cfg)["radar_encoder"].input_names}


def _run(cfg, model, path, frames):
    onnx.save(model, str(path))
    run = ort_runner({"radar_encoder": path})
    return [run("radar_encoder", _feeds(cfg, f))["radar_feats"] for f in frames]


def test_fp32_radar_encoder_matches_torch(radar):
    cfg, model, frames, ref, tmp = radar
    assert any(n.op_type == "TopK" or n.domain == "sparc" for n in model.graph.node)  # serialization / kNN
    tol = tolerance_for("fp32", "radar_feats")
    for got, want in zip(_run(cfg, model, tmp / "r32.onnx", frames), ref):
        assert np.abs(got - want).max() <= tol.limit(float(np.abs(want).max()))


def test_fp16_radar_encoder_meets_fp16_tolerance(radar):
    cfg, model, frames, ref, tmp = radar
    s32, s16 = graph_specs(cfg, "fp32")["radar_encoder"], graph_specs(cfg, "fp16")["radar_encoder"]
    cases = [Case(_feeds(cfg, f), {"radar_feats": r}) for f, r in zip(frames, ref)]
    keep, decisions = choose_fp32_nodes(model, "radar_encoder", s32, s16, cases, log=lambda m: None)
    m16 = convert_to_fp16(model, s16, set(keep))
    tol = tolerance_for("fp16", "radar_feats")
    for got, want in zip(_run(cfg, m16, tmp / "r16.onnx", frames), ref):
        assert got.dtype == np.float16
        assert np.abs(got.astype(np.float32) - want).max() <= tol.limit(float(np.abs(want).max()))
    assert decisions[0]["group"] == "all candidates FP32"
