"""sparc-init: config overrides, deterministic seeded init, BN calibration, the console script."""

from __future__ import annotations

import pytest
import torch

from sparc.cli_init import apply_overrides, main, seeded_module
from sparc.config import ConfigError, reduced_config
from sparc.modules.camera_backbone import CameraBackbone

torch.set_num_threads(2)


def _tensor_bytes(state_dict: dict[str, torch.Tensor]) -> dict[str, bytes]:
    return {k: v.numpy().tobytes() for k, v in state_dict.items()}


def test_overrides_are_parsed_with_the_field_types():
    cfg = apply_overrides(
        reduced_config("tiny"),
        ["image_size=128,352", "num_queries=30", "radar.grid_size=1", "sff_depth_max=80"],
    )
    assert cfg.image_size == (128, 352) and cfg.num_queries == 30
    assert cfg.radar.grid_size == 1.0 and isinstance(cfg.radar.grid_size, float)
    assert cfg.sff_depth_max == 80.0


@pytest.mark.parametrize(
    "assignment, message",
    [
        ("num_querys=3", "unknown field"),
        ("num_queries=3.5", "expected a int"),
        ("radar=3", "set its fields one by one"),
        ("image_size=100,352", "multiples of 32"),
        ("num_queries", "use FIELD=VALUE"),
    ],
)
def test_bad_override_raises_config_error_naming_the_problem(assignment, message):
    with pytest.raises(ConfigError, match=message):
        apply_overrides(reduced_config("tiny"), [assignment])


def test_bad_override_makes_the_cli_exit_2_with_a_message(tmp_path, capsys):
    assert main(["--variant", "tiny", "-o", str(tmp_path / "x.pt"), "--set", "num_querys=3"]) == 2
    assert "unknown field" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()


def test_seeded_init_is_bit_identical_for_a_seed_and_differs_across_seeds():
    cfg = reduced_config("tiny")
    a, b, c = (seeded_module(lambda: CameraBackbone(cfg), seed).state_dict() for seed in (0, 0, 1))
    assert _tensor_bytes(a) == _tensor_bytes(b)
    assert a["backbone.conv1.weight"].ne(c["backbone.conv1.weight"]).any()
    assert a["backbone.bn1.running_var"].ne(c["backbone.bn1.running_var"]).any()  # calibration is seeded too


def test_seeded_init_leaves_the_callers_rng_untouched():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    seeded_module(lambda: torch.nn.Linear(2, 2), seed=0)
    assert torch.equal(torch.rand(3), expected)


def test_bn_calibration_keeps_random_resnet101_features_in_fp16_range():
    from sparc.cli_init import calibration_images

    model = seeded_module(
        lambda: CameraBackbone(reduced_config("large")), 0, calibrate_bn=False
    )  # ResNet-101
    images = calibration_images(seed=7, n=2, size=(64, 192))  # not the calibration images themselves
    with torch.no_grad():
        before = max(f.abs().max().item() for f in model(images))
        model.calibrate_batchnorm(calibration_images(seed=0, n=2, size=(64, 192)))
        after = max(f.abs().max().item() for f in model(images))
    assert before > 65504 > 100 * after  # identity BN statistics overflow FP16; calibrated ones do not


def test_sparc_init_same_seed_writes_identical_state_tensors(tmp_path):
    from sparc.checkpoint import read_checkpoint

    paths = [tmp_path / "a.pt", tmp_path / "b.pt"]
    for path in paths:
        assert main(["--variant", "tiny", "--reduced", "--seed", "5", "-o", str(path)]) == 0
    (cfg, a, meta), (_, b, _) = (read_checkpoint(p) for p in paths)
    assert cfg == reduced_config("tiny") and meta["seed"] == 5
    assert _tensor_bytes(a) == _tensor_bytes(b)  # (different seeds differ: see the seeded_module test)
