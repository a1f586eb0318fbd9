"""The radar encoder graph: padded radar points -> per-point features (`radar_encoder` in sparc.spec).

Input points are (x, y, z, rcs, vx_comp, vy_comp, dt) in the reference frame with raw rcs. Inside:
padded slots are zeroed (so their values never matter), rcs is normalised by `cfg.rcs_norm`, xyz by
the point-cloud range to [0, 1], and the points go through the reduced PTv3 U-Net (`radar.mode ==
"ptv3"`, Small/Base/Large) or Tiny's neighbour aggregation (`"neighbour"`). Padded slots of the output
are exactly zero.

The serialization orders and pooling cells come in as int32 inputs (`sparc.spec.radar_index_specs`:
radar_perm, radar_inverse, radar_pool), computed exactly in numpy int64 by the radar preprocessing
(`sparc.runtime.preprocess.radar_order`): the 48-bit codes never enter the graph (OpenVINO and TensorRT
compute int64 in int32). A caller that passes points only (a training loop, a notebook) gets them
computed here by the same numpy code.
"""

from __future__ import annotations

import torch
from torch import nn

from sparc.config import SpaRCConfig
from sparc.errors import ModelError
from sparc.modules.neighbour_encoder import NeighbourEncoder
from sparc.modules.ptv3 import PTv3UNet
from sparc.runtime.preprocess.radar_order import RadarOrder
from sparc.spec import radar_index_specs


class RadarInputError(ModelError, ValueError):
    """Radar encoder inputs do not have the shape or dtype the config implies; the message says which."""


class RadarEncoder(nn.Module):
    """radar_points float32 [P, 7], radar_valid bool [P] -> radar_feats float32 [P, radar.out_channels]."""

    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        r = cfg.radar
        self.num_points = cfg.max_radar_points
        self.out_channels = r.out_channels
        self.order = RadarOrder(cfg)  # numpy int64 serialization/pooling -> int32 index inputs
        self.index_specs = radar_index_specs(cfg)
        pcr = torch.tensor(cfg.point_cloud_range, dtype=torch.float32)
        self.register_buffer("pcr_min", pcr[:3].clone(), persistent=False)
        self.register_buffer("pcr_size", pcr[3:] - pcr[:3], persistent=False)
        self.register_buffer("rcs_norm", torch.tensor(cfg.rcs_norm, dtype=torch.float32), persistent=False)
        self.body = PTv3UNet(r) if r.mode == "ptv3" else NeighbourEncoder(r)

    def _check(self, radar_points: torch.Tensor, radar_valid: torch.Tensor) -> None:
        p = self.num_points
        if tuple(radar_points.shape) != (p, 7) or radar_points.dtype != torch.float32:
            raise RadarInputError(
                f"radar_points must be float32 [{p}, 7] (max_radar_points={p}), got "
                f"{radar_points.dtype} {list(radar_points.shape)}; pad or reduce the points"
            )
        if tuple(radar_valid.shape) != (p,) or radar_valid.dtype != torch.bool:
            raise RadarInputError(
                f"radar_valid must be bool [{p}], got {radar_valid.dtype} {list(radar_valid.shape)}"
            )

    def normalise(self, points: torch.Tensor) -> torch.Tensor:
        """Network input features: xyz / range to [0, 1], standardised rcs, raw velocities and dt. [P, 7]."""
        xyz = (points[:, :3] - self.pcr_min) / self.pcr_size  # (P, 3)
        rcs = (points[:, 3:4] - self.rcs_norm[0]) / self.rcs_norm[1]  # (P, 1)
        return torch.cat([xyz, rcs, points[:, 4:]], dim=1)  # (P, 7)

    def indices(self, radar_points: torch.Tensor, radar_valid: torch.Tensor) -> list[torch.Tensor]:
        """The index inputs computed from the points (numpy, exact), on the points' device."""
        arrays = self.order(radar_points.detach().cpu().numpy(), radar_valid.detach().cpu().numpy())
        return [torch.from_numpy(arrays[t.name]).to(radar_points.device) for t in self.index_specs]

    def forward(
        self,
        radar_points: torch.Tensor,
        radar_valid: torch.Tensor,
        radar_perm: torch.Tensor | None = None,
        radar_inverse: torch.Tensor | None = None,
        radar_pool: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Index inputs as in sparc.spec.radar_index_specs (Tiny: radar_perm only); None: computed here."""
        self._check(radar_points, radar_valid)
        if radar_perm is None:
            radar_perm, *rest = self.indices(radar_points, radar_valid)
            radar_inverse, radar_pool = (*rest, None, None)[:2]
        points = torch.where(radar_valid[:, None], radar_points, torch.zeros_like(radar_points))  # (P, 7)
        xyz = points[:, :3]  # (P, 3) metres
        feats = self.normalise(points)  # (P, 7)
        if isinstance(self.body, PTv3UNet):
            feats = self.body(feats, xyz, radar_valid, radar_perm, radar_inverse, radar_pool)  # (P, C)
        else:
            feats = self.body(feats, xyz, radar_valid, radar_perm)  # (P, C)
        return torch.where(radar_valid[:, None], feats, torch.zeros_like(feats))
