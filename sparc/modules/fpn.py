"""Two-level feature pyramid (FPN) over the backbone's C4 and C5.

Lateral 1x1 convs bring C4/C5 to `out_channels`; the top-down path adds the nearest-upsampled (x2)
coarse level to the fine one; a 3x3 conv smooths each level. Outputs are at strides 16 and 32 with
`out_channels` (cfg.embed_dims = 256) channels, as StreamPETR/Far3D's neck (no extra levels, no norm).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class FPN(nn.Module):
    """in_channels = (C4 channels, C5 channels) -> two maps of `out_channels` at strides 16 and 32."""

    def __init__(self, in_channels: tuple[int, int], out_channels: int = 256):
        super().__init__()
        self.lateral_convs = nn.ModuleList(nn.Conv2d(c, out_channels, kernel_size=1) for c in in_channels)
        self.fpn_convs = nn.ModuleList(
            nn.Conv2d(out_channels, out_channels, kernel_size=3, padding=1) for _ in in_channels
        )
        self._init_weights()

    def _init_weights(self) -> None:
        """Xavier-uniform weights, zero bias (mmdet's FPN init)."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, c4: torch.Tensor, c5: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        p5 = self.lateral_convs[1](c5)  # (N, C, H/32, W/32)
        up = F.interpolate(p5, scale_factor=2.0, mode="nearest")  # (N, C, H/16, W/16)
        p4 = self.lateral_convs[0](c4) + up  # (N, C, H/16, W/16)
        return self.fpn_convs[0](p4), self.fpn_convs[1](p5)
