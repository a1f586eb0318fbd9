"""Quantisation-aware fine-tuning: the fake quantisation's scheme, placement and a short QAT run."""

import numpy as np
import onnx
import pytest
import torch
from onnxruntime.quantization.quant_utils import quantize_data

from sparc.checkpoint import read_checkpoint, save_model
from sparc.config import reduced_config
from sparc.model import build_model
from sparc.train import TrainConfig, TrainError
from sparc.train import qat as q
from sparc.train.trainer import Trainer

from .conftest import FAST_MODEL, fast_config

FREEZE_AFTER = 2  # the short run's observers freeze after this many of its 3 steps


def _fast_model():
    torch.manual_seed(0)
    return build_model(reduced_config("tiny").replace(**FAST_MODEL))


@pytest.fixture(scope="module")
def qat_run(recording, tmp_path_factory):
    """A 3-step QAT fine-tune of a seeded fast model; (trainer, scales after each step)."""
    tmp = tmp_path_factory.mktemp("qat")
    init = save_model(tmp / "init.pt", _fast_model())
    tc = fast_config(recording, tmp / "qat.pt", init=str(init), qat=True)
    tc.qat_freeze_observers_after = FREEZE_AFTER
    trainer = Trainer(tc)
    scales = []
    for _ in range(tc.steps):
        trainer.records.append(trainer.train_step())
        scales.append(trainer.qat.meta()["graphs"]["camera_backbone"])
    trainer.save()
    return trainer, scales


def test_weight_fake_quant_equals_onnxruntime_per_channel_symmetric_int8():
    w = torch.randn(4, 3, 3, 3) * torch.tensor([0.01, 0.1, 1.0, 5.0]).view(4, 1, 1, 1)
    got = q.fake_quant_weight(w)
    for c in range(w.shape[0]):
        zero, scale, qw = quantize_data(w[c].numpy().ravel(), onnx.TensorProto.INT8, symmetric=True)
        want = (qw.astype(np.float32) - zero) * scale
        np.testing.assert_allclose(got[c].numpy().ravel(), want, rtol=1e-6, atol=0, err_msg=f"channel {c}")


def test_fake_quant_leaves_the_state_dict_keys_alone():
    model = _fast_model()
    before = list(model.state_dict())
    q.attach(model)
    assert list(model.state_dict()) == before


def test_every_camera_conv_is_fake_quantised_and_nothing_else():
    model = _fast_model()
    sim = q.attach(model)
    convs = {n for n, m in model.camera.named_modules() if isinstance(m, torch.nn.Conv2d)}
    assert {p for _, p in sim.convs} == convs and len(convs) > 0


def test_fake_quant_changes_the_camera_output_and_detach_restores_it():
    model = _fast_model()
    images = torch.randint(0, 256, (2, 64, 160, 3), dtype=torch.uint8)
    with torch.no_grad():
        ref = model.camera(images)
        sim = q.attach(model)
        fake = model.camera(images)
        sim.detach()
        back = model.camera(images)
    assert any(not torch.equal(a, b) for a, b in zip(ref, fake))
    assert all(torch.equal(a, b) for a, b in zip(ref, back))


def test_following_batchnorm_reads_the_torchvision_names():
    bn, conv = torch.nn.BatchNorm2d(4), torch.nn.Conv2d(4, 4, 1)
    modules = {"conv1": conv, "bn1": bn, "l.0.conv2": conv, "l.0.bn2": bn, "l.0.downsample.0": conv}
    modules |= {"l.0.downsample.1": bn, "fpn.lateral_convs.0": conv, "fpn.lateral_convs.1": conv}
    assert q.following_batchnorm(modules, "conv1") == "bn1"
    assert q.following_batchnorm(modules, "l.0.conv2") == "l.0.bn2"
    assert q.following_batchnorm(modules, "l.0.downsample.0") == "l.0.downsample.1"
    assert q.following_batchnorm(modules, "fpn.lateral_convs.0") is None  # followed by a Conv


def test_every_camera_batchnorm_is_folded_into_exactly_one_fake_quantised_conv():
    model = _fast_model()
    sim = q.attach(model)
    bns = {n for n, m in model.camera.named_modules() if isinstance(m, torch.nn.BatchNorm2d)}
    paired = [bn_path for bn_path, _ in sim.batchnorms.values()]
    assert sorted(paired) == sorted(bns) and len(bns) > 0


def test_a_folded_convs_output_is_observed_after_its_batchnorm():
    model = _fast_model()
    sim = q.attach(model)
    (graph, path), (bn_path, bn) = next(iter(sim.batchnorms.items()))
    bn.running_var.fill_(4.0)  # a BatchNorm that moves its input: ranges halved, shifted by 0.5
    bn.bias.data.fill_(0.5)
    seen = []
    bn.register_forward_pre_hook(lambda m, args: seen.append(args[0].detach().clone()))
    with torch.no_grad():
        model.camera(torch.randint(0, 256, (2, 64, 160, 3), dtype=torch.uint8))
        after_bn = type(bn).forward(bn, seen[0])  # the plain BatchNorm of the Conv's output
    obs = sim.quantisers[q._key(graph, path, "out")].activation_post_process
    assert torch.isclose(obs.min_val, after_bn.min()) and torch.isclose(obs.max_val, after_bn.max())
    assert not torch.isclose(obs.max_val, seen[0].max())  # not the pre-BN range


def test_qat_without_an_init_checkpoint_is_refused(tmp_path):
    with pytest.raises(TrainError, match="--init"):
        TrainConfig(data="x", out=str(tmp_path / "x.pt"), qat=True)


def test_qat_steps_keep_the_loss_finite(qat_run):
    trainer, _ = qat_run
    assert all(np.isfinite(r.loss) for r in trainer.records) and len(trainer.records) == 3


def test_observers_freeze_after_the_configured_step(qat_run):
    _, scales = qat_run
    assert scales[0] != scales[1]  # still observing: the second frame moved the scales
    assert scales[FREEZE_AFTER - 1] == scales[-1]


def test_qat_checkpoint_carries_a_scale_for_every_fake_quantised_conv(qat_run):
    trainer, _ = qat_run
    _, _, meta = read_checkpoint(trainer.tc.out)
    saved = meta[q.META_KEY]["graphs"]["camera_backbone"]
    assert set(saved) == {p for _, p in trainer.qat.convs}
    for path, sides in saved.items():
        for scale, zero in (sides["in"], sides["out"]):
            assert scale > 0 and q.ACT_QMIN <= zero <= q.ACT_QMAX, path
