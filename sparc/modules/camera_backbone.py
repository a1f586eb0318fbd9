"""The camera stream: uint8 BGR images -> two FPN levels (the `camera_backbone` graph).

Normalisation lives inside the module (and so inside the exported graph): the runtime feeds the
decoded, resized and cropped JPEGs as they are. Interface: `sparc.spec.camera_backbone_spec`.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from sparc.config import SpaRCConfig
from sparc.modules.fpn import FPN
from sparc.modules.resnet import ResNet

# ImageNet statistics in RGB order, on the 0..255 scale (torchvision / mmdet defaults).
IMAGE_MEAN_RGB = (123.675, 116.28, 103.53)
IMAGE_STD_RGB = (58.395, 57.12, 57.375)


class CameraBackbone(nn.Module):
    """ResNet (`backbone`) + two-level FPN (`neck`) with the input normalisation in front.

    forward(images uint8 (N, H, W, 3) BGR) -> (img_feats_s16 (N, C, H/16, W/16),
    img_feats_s32 (N, C, H/32, W/32)), float32, C = cfg.embed_dims.
    """

    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        self.cfg = cfg
        self.backbone = ResNet(cfg.backbone_depth)
        self.neck = FPN(self.backbone.out_channels, cfg.embed_dims)
        # Constants, not weights: kept out of the state_dict so checkpoints hold only learned tensors.
        self.register_buffer("mean", torch.tensor(IMAGE_MEAN_RGB).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGE_STD_RGB).view(1, 3, 1, 1), persistent=False)

    def normalize(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 BGR (N, H, W, 3) -> normalised float32 RGB (N, 3, H, W)."""
        x = images.permute(0, 3, 1, 2).float()  # (N, 3, H, W), BGR
        x = x.flip(1)  # (N, 3, H, W), RGB
        return (x - self.mean) / self.std

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.normalize(images)  # (N, 3, H, W)
        c4, c5 = self.backbone(x)  # (N, C4, H/16, W/16), (N, C5, H/32, W/32)
        return self.neck(c4, c5)  # (N, C, H/16, W/16), (N, C, H/32, W/32)

    @torch.no_grad()
    def calibrate_batchnorm(self, images: torch.Tensor) -> None:
        """Set every BatchNorm's running mean/var to the statistics of `images` (uint8 (N, H, W, 3) BGR).

        For random-init checkpoints: with identity BN statistics a randomly initialised ResNet-101's
        activations grow past FP16's range (~1e5 at C5), which no trained model does. One train-mode
        pass in float64 (cumulative averages), rounded to float32, so the result does not depend on
        thread count or CPU kernels. Weights are unchanged; the module is left in eval mode.
        """
        ref = copy.deepcopy(self.backbone).double().train()
        for m in ref.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.reset_running_stats()
                m.momentum = None  # cumulative average: one batch -> exactly its statistics
        ref(self.normalize(images).double())  # (N, 3, H, W) float64
        calibrated = dict(ref.named_buffers())
        for name, buf in self.backbone.named_buffers():
            buf.copy_(calibrated[name].to(buf.dtype))
        self.eval()
