"""ResNet-18/34/50/101 image backbone with torchvision's parameter names.

The module tree mirrors torchvision's `ResNet` (conv1, bn1, layer1..layer4; blocks with
conv1/bn1/conv2/bn2[/conv3/bn3] and downsample.0/downsample.1; Bottleneck strides on conv2, "v1.5"),
so a torchvision ImageNet state_dict loads with strict key matching once its `fc.*` keys are dropped
(`sparc.pretrained.load_torchvision_resnet`). There is no avgpool/fc: the camera stream needs only
C4 (stride 16) and C5 (stride 32). Written without a torchvision dependency.
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.config import RESNET_DEPTHS

# depth -> (block kind, blocks per stage)
_LAYOUT: dict[int, tuple[str, tuple[int, int, int, int]]] = {
    18: ("basic", (2, 2, 2, 2)),
    34: ("basic", (3, 4, 6, 3)),
    50: ("bottleneck", (3, 4, 6, 3)),
    101: ("bottleneck", (3, 4, 23, 3)),
}


def _conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, kernel_size=3, stride=stride, padding=1, bias=False)


def _conv1x1(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, kernel_size=1, stride=stride, bias=False)


def _downsample(cin: int, cout: int, stride: int) -> nn.Sequential | None:
    """Projection shortcut (downsample.0 conv, downsample.1 BN) when the block changes shape."""
    if stride == 1 and cin == cout:
        return None
    return nn.Sequential(_conv1x1(cin, cout, stride), nn.BatchNorm2d(cout))


class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual (ResNet-18/34)."""

    expansion = 1

    def __init__(self, cin: int, width: int, stride: int = 1):
        super().__init__()
        self.conv1 = _conv3x3(cin, width, stride)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = _conv3x3(width, width)
        self.bn2 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _downsample(cin, width, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (carries the stride), 1x1 expand by 4, with a residual (ResNet-50/101)."""

    expansion = 4

    def __init__(self, cin: int, width: int, stride: int = 1):
        super().__init__()
        cout = width * self.expansion
        self.conv1 = _conv1x1(cin, width)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = _conv3x3(width, width, stride)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = _conv1x1(width, cout)
        self.bn3 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _downsample(cin, cout, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """ResNet trunk returning (C4, C5): features at stride 16 and stride 32.

    Input: normalised float images (N, 3, H, W) with H, W multiples of 32.
    `out_channels` = (channels of C4, channels of C5), e.g. (256, 512) for ResNet-18, (1024, 2048) for 50.
    """

    def __init__(self, depth: int = 50):
        super().__init__()
        if depth not in _LAYOUT:
            raise ValueError(f"ResNet depth={depth}: use one of {RESNET_DEPTHS}")
        kind, blocks = _LAYOUT[depth]
        block = BasicBlock if kind == "basic" else Bottleneck
        self.depth = depth
        self.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        cin = 64
        for i, (width, n) in enumerate(zip((64, 128, 256, 512), blocks)):
            stride = 1 if i == 0 else 2
            layers = []
            for j in range(n):
                layers.append(block(cin, width, stride if j == 0 else 1))
                cin = width * block.expansion
            self.add_module(f"layer{i + 1}", nn.Sequential(*layers))
        self.out_channels = (256 * block.expansion, 512 * block.expansion)
        self._init_weights()

    def _init_weights(self) -> None:
        """torchvision's default init: Kaiming-normal (fan_out, ReLU) convs, BN weight 1 / bias 0."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))  # (N, 64, H/4, W/4)
        x = self.layer2(self.layer1(x))  # (N, 128 * e, H/8, W/8)
        c4 = self.layer3(x)  # (N, 256 * e, H/16, W/16)
        c5 = self.layer4(c4)  # (N, 512 * e, H/32, W/32)
        return c4, c5
