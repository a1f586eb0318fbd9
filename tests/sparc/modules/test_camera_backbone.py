"""CameraBackbone: shapes per backbone depth, normalisation inside the graph, torchvision weight names."""

from __future__ import annotations

import pytest
import torch

from sparc.checkpoint import CheckpointError
from sparc.config import PRESETS, reduced_config
from sparc.modules.camera_backbone import CameraBackbone
from sparc.modules.resnet import ResNet
from sparc.pretrained import load_torchvision_resnet

torch.set_num_threads(2)

# torchvision's published layouts (torchvision/models/resnet.py): blocks per stage and block kind.
TV_LAYOUT = {
    18: ("basic", [2, 2, 2, 2]),
    34: ("basic", [3, 4, 6, 3]),
    50: ("bottleneck", [3, 4, 6, 3]),
    101: ("bottleneck", [3, 4, 23, 3]),
}


def _bn(prefix: str, c: int) -> dict[str, tuple]:
    return {
        f"{prefix}.weight": (c,),
        f"{prefix}.bias": (c,),
        f"{prefix}.running_mean": (c,),
        f"{prefix}.running_var": (c,),
        f"{prefix}.num_batches_tracked": (),
    }


def torchvision_resnet_shapes(depth: int) -> dict[str, tuple]:
    """Key -> shape of torchvision's resnet{depth}().state_dict(), built from its documented layout."""
    kind, counts = TV_LAYOUT[depth]
    e = 1 if kind == "basic" else 4
    shapes = {"conv1.weight": (64, 3, 7, 7), **_bn("bn1", 64)}
    cin = 64
    for stage, (planes, n) in enumerate(zip([64, 128, 256, 512], counts), start=1):
        for b in range(n):
            p = f"layer{stage}.{b}"
            if kind == "basic":
                convs = [(cin, planes, 3), (planes, planes, 3)]
            else:
                convs = [(cin, planes, 1), (planes, planes, 3), (planes, planes * e, 1)]
            for i, (ci, co, k) in enumerate(convs, start=1):
                shapes[f"{p}.conv{i}.weight"] = (co, ci, k, k)
                shapes.update(_bn(f"{p}.bn{i}", co))
            if b == 0 and (stage > 1 or cin != planes * e):
                shapes[f"{p}.downsample.0.weight"] = (planes * e, cin, 1, 1)
                shapes.update(_bn(f"{p}.downsample.1", planes * e))
            cin = planes * e
    shapes.update({"fc.weight": (1000, 512 * e), "fc.bias": (1000,)})
    return shapes


def torchvision_state_dict(depth: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        k: (
            torch.randint(0, 100, s, generator=g)
            if k.endswith("num_batches_tracked")
            else torch.randn(s, generator=g)
        )
        for k, s in torchvision_resnet_shapes(depth).items()
    }


@pytest.mark.parametrize("depth", sorted({18, 34} | {c.backbone_depth for c in PRESETS.values()}))
def test_output_shapes_are_stride_16_and_32_with_embed_dims_channels(depth):
    cfg = reduced_config("tiny", backbone_depth=depth)
    model = CameraBackbone(cfg).eval()
    images = torch.randint(0, 256, (2, 64, 192, 3), dtype=torch.uint8)
    with torch.no_grad():
        s16, s32 = model(images)
    assert s16.shape == (2, 256, 4, 12) and s32.shape == (2, 256, 2, 6)
    assert s16.dtype == torch.float32 and s32.dtype == torch.float32


def _first_conv_input(model: CameraBackbone, images: torch.Tensor) -> torch.Tensor:
    seen = []
    handle = model.backbone.conv1.register_forward_pre_hook(lambda _m, args: seen.append(args[0].clone()))
    with torch.no_grad():
        model(images)
    handle.remove()
    return seen[0]


def test_normalisation_maps_bgr_pixels_to_imagenet_standardised_rgb():
    model = CameraBackbone(reduced_config("tiny")).eval()
    b, g, r = 10, 200, 30
    images = torch.tensor([b, g, r], dtype=torch.uint8).expand(1, 32, 32, 3).contiguous()
    x = _first_conv_input(model, images)  # (1, 3, 32, 32)
    expected = [(r - 123.675) / 58.395, (g - 116.28) / 57.12, (b - 103.53) / 57.375]
    for c in range(3):
        torch.testing.assert_close(x[0, c], torch.full((32, 32), expected[c]), rtol=0, atol=1e-6)


def test_mean_colour_image_is_zero_after_normalisation():
    model = CameraBackbone(reduced_config("tiny")).eval()
    mean_bgr = torch.tensor([103.53, 116.28, 123.675]).round().to(torch.uint8)  # nearest uint8 colour
    x = _first_conv_input(model, mean_bgr.expand(1, 32, 32, 3).contiguous())
    assert x.abs().max() < 0.5 / 57.0  # only the uint8 rounding of the mean remains


@pytest.mark.parametrize("depth", [18, 34, 50, 101])
def test_resnet_parameter_names_and_shapes_match_torchvision(depth):
    ours = {k: tuple(v.shape) for k, v in ResNet(depth).state_dict().items()}
    tv = {k: s for k, s in torchvision_resnet_shapes(depth).items() if not k.startswith("fc.")}
    assert ours == tv


def test_torchvision_layout_counts_match_published_state_dict_sizes():
    # torchvision: len(resnet18().state_dict()) == 122, len(resnet50().state_dict()) == 320
    assert len(torchvision_resnet_shapes(18)) == 122 and len(torchvision_resnet_shapes(50)) == 320


def test_torchvision_weights_load_strictly_without_fc():
    model = CameraBackbone(reduced_config("small"))  # ResNet-50
    tv = torchvision_state_dict(50)
    report = load_torchvision_resnet(model, tv, strict=True)
    assert sorted(report.dropped) == ["fc.bias", "fc.weight"]
    assert report.missing == [] and report.unexpected == []
    ours = model.backbone.state_dict()
    assert all(torch.equal(ours[k], v) for k, v in tv.items() if not k.startswith("fc."))


def test_foreign_key_in_torchvision_weights_is_named():
    model = CameraBackbone(reduced_config("tiny"))
    tv = {**torchvision_state_dict(18), "foreign.weight": torch.zeros(3)}
    with pytest.raises(CheckpointError, match="1 unexpected keys: foreign.weight"):
        load_torchvision_resnet(model, tv, strict=True)
    report = load_torchvision_resnet(model, tv, strict=False)
    assert report.unexpected == ["foreign.weight"] and report.missing == []


def test_resnet50_weights_for_resnet18_backbone_report_shape_mismatch():
    with pytest.raises(
        CheckpointError,
        match=r"shape mismatches: layer1\.0\.conv1\.weight "
        r"\(model \(64, 64, 3, 3\), checkpoint \(64, 64, 1, 1\)\)",
    ):
        load_torchvision_resnet(
            CameraBackbone(reduced_config("tiny")), torchvision_state_dict(50), strict=False
        )
