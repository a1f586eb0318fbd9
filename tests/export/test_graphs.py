"""One stage module as one ONNX graph: the exported fusion decoder counts and computes what the torch
module does."""

import math

import numpy as np
import pytest
import torch

from sparc.config import reduced_config
from sparc.export.graphs import export_graph
from sparc.model import build_model
from sparc.reference import TorchReference
from sparc.spec import VIEWS_DROPPED, graph_specs
from sparc.synth.frames import synthetic_frames

torch.set_num_threads(2)


def _forward_cameras(yaws_deg, image_size) -> np.ndarray:
    """ego2img [n, 4, 4]: 70 degree pinhole cameras at the origin yawed by yaws_deg (ego x forward)."""
    h, w = image_size
    f = w / 2.0 / math.tan(math.radians(35.0))
    intr = np.array([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])
    mats = []
    for yaw in np.radians(yaws_deg):
        m = np.eye(4)
        m[:3, :3] = intr @ np.array(
            [[np.sin(yaw), -np.cos(yaw), 0], [0, 0, -1], [np.cos(yaw), np.sin(yaw), 0]]
        )
        mats.append(m)
    return np.stack(mats).astype(np.float32)


@pytest.fixture(scope="module")
def overlapping_decoder(tmp_path_factory):
    """(ONNX Runtime session, torch reference, decoder feeds) of a reduced tiny model on three cameras
    yawed -20, 0, 20 degrees (a forward cone seen by all three) that samples 2 views per point, with
    RAR offsets (randomly weighted)."""
    from sparc.runtime.engine.backends import ort_sessions

    cfg = reduced_config(
        "tiny",
        num_cams=3,
        camera_names=("L", "F", "R"),
        num_decoder_layers=2,
        max_views_per_point=2,
        rar_offsets=True,
    )
    torch.manual_seed(0)
    model = build_model(cfg)
    with torch.no_grad():  # trained offsets: the zero-initialised projections would hide the path
        for layer in model.decoder.layers:
            layer.rar.offset_proj.weight.normal_(0, 0.5)
    ref = TorchReference(model)
    spec = graph_specs(cfg)["fusion_decoder"]
    frame = synthetic_frames(cfg, 1)[0]
    frame["ego2img"] = _forward_cameras((-20.0, 0.0, 20.0), cfg.image_size)
    outs = {**ref.run_graph("camera_backbone", frame), **ref.run_graph("radar_encoder", frame)}
    state = {t.name: np.zeros(t.shape, t.dtype) for t in spec.state_inputs}
    feeds = {t.name: {**frame, **state, **outs}[t.name].astype(t.dtype) for t in spec.inputs}
    path = tmp_path_factory.mktemp("decoder") / "fusion_decoder.onnx"
    path.write_bytes(export_graph(ref.model.stage("fusion_decoder"), spec, arrays=feeds).SerializeToString())
    session = ort_sessions.create_session(str(path), intra_op_threads=2, allow_spinning=False, log_severity=3)
    return session, ref, feeds


def test_exported_decoder_counts_the_views_dropped_that_torch_counts(overlapping_decoder):
    session, ref, feeds = overlapping_decoder
    want = ref.run_graph("fusion_decoder", feeds)[VIEWS_DROPPED]
    (got,) = session.run([VIEWS_DROPPED], {i.name: feeds[i.name] for i in session.get_inputs()})
    assert got.dtype == np.int64 and got.shape == (1,)
    assert want[0] > 0 and got.tolist() == want.tolist()


def test_exported_decoder_with_rar_offsets_computes_what_torch_computes(overlapping_decoder):
    session, ref, feeds = overlapping_decoder
    want = ref.run_graph("fusion_decoder", feeds)["scores"]  # (D,) descending: ties at the cut agree
    (got,) = session.run(["scores"], {i.name: feeds[i.name] for i in session.get_inputs()})
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=1e-4)
    paper = build_model(ref.model.cfg.replace(rar_offsets=False))
    paper.load_state_dict(ref.model.state_dict(), strict=False)
    without = TorchReference(paper).run_graph("fusion_decoder", feeds)["scores"]
    assert np.abs(without - want).max() > 1e-3  # the offsets changed the detections
