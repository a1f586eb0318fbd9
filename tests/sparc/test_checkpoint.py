"""Checkpoint I/O: bit-exact round trips, safe loading, and errors that say what is wrong."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest
import torch

from sparc.checkpoint import (
    CheckpointError,
    checkpoint_sha256,
    load_model,
    load_state_dict_checked,
    read_checkpoint,
    save_checkpoint,
)
from sparc.config import get_config, reduced_config
from sparc.model import SpaRC
from sparc.modules.camera_backbone import CameraBackbone

torch.set_num_threads(2)
SUFFIXES = [".pt", ".safetensors"]


def _camera(variant: str = "tiny", seed: int = 0) -> CameraBackbone:
    torch.manual_seed(seed)
    model = CameraBackbone(reduced_config(variant))
    for m in model.modules():  # non-trivial BN statistics, so they must round-trip too
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 2.0)
    return model.eval()


def _images(seed: int = 1) -> torch.Tensor:
    return torch.randint(
        0, 256, (2, 64, 192, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(seed)
    )


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_round_trip_reproduces_camera_backbone_outputs_bit_exactly(tmp_path, suffix):
    model = _camera()
    path = save_checkpoint(tmp_path / f"cam{suffix}", model.cfg, model.state_dict(), {"seed": 0})
    cfg, state_dict, meta = read_checkpoint(path)
    assert cfg == model.cfg and meta == {"seed": 0}
    restored = CameraBackbone(cfg).eval()
    load_state_dict_checked(restored, state_dict)
    with torch.no_grad():
        for a, b in zip(model(_images()), restored(_images())):
            assert torch.equal(a, b)


def test_pickle_payload_is_refused_without_executing_it(tmp_path):
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    path = tmp_path / "evil.pt"
    torch.save({"format": "sparc-checkpoint", "format_version": 1, "state_dict": {}, "x": Payload()}, path)
    with pytest.raises(CheckpointError, match="refused"):
        read_checkpoint(path)
    assert not marker.exists()


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_truncated_file_raises_checkpoint_error(tmp_path, suffix):
    model = _camera()
    path = save_checkpoint(tmp_path / f"cam{suffix}", model.cfg, model.state_dict())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupted or truncated"):
        read_checkpoint(path)


def test_missing_file_says_not_found(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        read_checkpoint(tmp_path / "nope.pt")


def test_empty_file_says_empty(tmp_path):
    (tmp_path / "empty.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match="empty"):
        read_checkpoint(tmp_path / "empty.pt")


def test_bare_state_dict_is_not_a_sparc_checkpoint(tmp_path):
    torch.save(_camera().backbone.state_dict(), tmp_path / "resnet.pth")
    with pytest.raises(CheckpointError, match="not a sparc checkpoint.*bare state_dict"):
        read_checkpoint(tmp_path / "resnet.pth")


def test_newer_format_version_is_refused(tmp_path):
    cfg = reduced_config("tiny")
    torch.save(
        {
            "format": "sparc-checkpoint",
            "format_version": 99,
            "config": cfg.to_dict(),
            "state_dict": {},
            "meta": {},
        },
        tmp_path / "future.pt",
    )
    with pytest.raises(CheckpointError, match="format_version=99"):
        read_checkpoint(tmp_path / "future.pt")


def test_non_json_meta_is_rejected_at_save(tmp_path):
    with pytest.raises(CheckpointError, match="JSON"):
        save_checkpoint(tmp_path / "x.pt", reduced_config("tiny"), {}, {"bad": object()})
    assert not list(tmp_path.iterdir())  # nothing half-written left behind


def test_other_variant_weights_name_missing_unexpected_and_shape_mismatched_keys():
    small = CameraBackbone(reduced_config("small"))  # ResNet-50 into a ResNet-18 backbone
    with pytest.raises(CheckpointError) as err:
        load_state_dict_checked(_camera("tiny"), small.state_dict())
    msg = str(err.value)
    assert "unexpected keys: backbone.layer1.0.conv3.weight" in msg
    assert "missing keys" not in msg  # every ResNet-18 name exists in ResNet-50
    assert "backbone.layer1.0.conv1.weight (model (64, 64, 3, 3), checkpoint (64, 64, 1, 1))" in msg


def test_mismatch_listing_shows_ten_names_and_the_count():
    sd = {f"extra.{i}": torch.zeros(1) for i in range(25)}
    sd.update(_camera().state_dict())
    with pytest.raises(
        CheckpointError, match=r"25 unexpected keys: extra\.0, .*extra\.9, \.\.\. \(\+15 more\)"
    ):
        load_state_dict_checked(_camera(), sd)


def test_non_strict_load_returns_missing_and_unexpected(tmp_path):
    model = _camera()
    sd = dict(model.state_dict())
    sd.pop("neck.fpn_convs.0.bias")
    sd["foreign"] = torch.zeros(1)
    missing, unexpected = load_state_dict_checked(model, sd, strict=False)
    assert missing == ["neck.fpn_convs.0.bias"] and unexpected == ["foreign"]


def test_expected_variant_mismatch_is_refused(tmp_path):
    model = _camera()
    path = save_checkpoint(tmp_path / "tiny.pt", model.cfg, model.state_dict())
    with pytest.raises(CheckpointError, match="variant 'tiny', expected 'base'"):
        load_model(path, expect_variant="base")


def test_sha256_is_the_file_digest_and_changes_with_the_weights(tmp_path):
    a = save_checkpoint(tmp_path / "a.pt", reduced_config("tiny"), {"w": torch.zeros(4)})
    b = save_checkpoint(tmp_path / "b.pt", reduced_config("tiny"), {"w": torch.ones(4)})
    assert checkpoint_sha256(a) == hashlib.sha256(a.read_bytes()).hexdigest()
    assert checkpoint_sha256(a) != checkpoint_sha256(b)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_same_content_gives_identical_file_bytes_whatever_the_file_name(tmp_path, suffix):
    model = _camera()
    a = save_checkpoint(tmp_path / f"a{suffix}", model.cfg, model.state_dict(), {"seed": 0, "note": "x"})
    b = save_checkpoint(
        tmp_path / f"other_name{suffix}", model.cfg, model.state_dict(), {"seed": 0, "note": "x"}
    )
    assert a.read_bytes() == b.read_bytes()


def test_plain_safetensors_file_is_not_a_sparc_checkpoint(tmp_path):
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(2)}, str(tmp_path / "plain.safetensors"))
    with pytest.raises(CheckpointError, match="not a sparc checkpoint"):
        read_checkpoint(tmp_path / "plain.safetensors")


def test_save_is_atomic_and_leaves_no_temporary_files(tmp_path):
    save_checkpoint(tmp_path / "m.pt", reduced_config("tiny"), {"w": torch.zeros(4)})
    assert sorted(os.listdir(tmp_path)) == ["m.pt"]


def _frame(cfg) -> dict[str, torch.Tensor]:
    """A synthetic frame: random images and radar points, forward-looking pinhole cameras."""
    g = torch.Generator().manual_seed(3)
    h, w = cfg.image_size
    p = cfg.max_radar_points
    points = torch.rand(p, 7, generator=g) * torch.tensor([80.0, 80.0, 4.0, 20.0, 10.0, 10.0, 0.5])
    points[:, :2] -= 40.0
    valid = torch.arange(p) < p // 2
    k = torch.tensor(
        [[100.0, 0.0, w / 2, 0.0], [0.0, 100.0, h / 2, 0.0], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1.0]]
    )
    axes = torch.tensor([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0, 0, 0, 1.0]])
    return {
        "images": torch.randint(0, 256, (cfg.num_cams, h, w, 3), dtype=torch.uint8, generator=g),
        "radar_points": points * valid[:, None],
        "radar_valid": valid,
        "ego2img": (k @ axes).expand(cfg.num_cams, 4, 4).contiguous(),
        "ego_delta": torch.eye(4),
        "dt": torch.tensor([0.5]),
        "prev_exists": torch.tensor([1.0]),
    }


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_full_model_round_trip_reproduces_outputs_bit_exactly(tmp_path, suffix):
    from sparc.checkpoint import save_model
    from sparc.model import build_model

    torch.manual_seed(0)
    model = build_model(reduced_config("tiny"))
    path = save_model(tmp_path / f"tiny{suffix}", model)
    restored = load_model(path, expect_variant="tiny")
    frame = _frame(model.cfg)
    with torch.no_grad():
        outs = [m(frame, m.initial_state()) for m in (model, restored)]
    for part_a, part_b in zip(*outs):  # (detections, new state) of each model
        for name in part_a:
            torch.testing.assert_close(part_a[name], part_b[name], rtol=0, atol=0, equal_nan=True)


def test_wrong_variant_checkpoint_names_the_mismatched_keys(tmp_path):
    from sparc.model import build_model

    torch.manual_seed(0)
    small = build_model(reduced_config("small"))
    path = save_checkpoint(tmp_path / "mixed.pt", reduced_config("tiny"), small.state_dict())
    with pytest.raises(CheckpointError, match=r"does not fit the model.*camera\.backbone\.layer1\.0\.conv3"):
        load_model(path)


REFERENCE = Path(__file__).resolve().parents[2] / "checkpoints" / "tiny-synthetic.safetensors"


@pytest.mark.skipif(not REFERENCE.is_file(), reason="no committed reference checkpoint")
def test_the_committed_reference_checkpoint_loads_as_tiny_with_its_training_record():
    cfg, state_dict, meta = read_checkpoint(REFERENCE)
    assert cfg.name == "tiny" and cfg.architecture() == get_config("tiny").architecture()
    load_state_dict_checked(SpaRC(cfg), {k: v.float() for k, v in state_dict.items()}, strict=True)
    assert meta["storage_dtype"] == "fp16" and meta["training"]["logged_steps"] > 0
    assert all(torch.isfinite(v).all() for v in state_dict.values() if v.is_floating_point())
