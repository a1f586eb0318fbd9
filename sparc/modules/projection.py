"""Reference-frame points -> network-input pixels, shared by SFF and perspective aggregation.

`ego2img[n]` maps a homogeneous reference-frame point to (u*z, v*z, z, 1) in the pixels of camera n's
network input (sparc.spec). Geometry stays float32 whatever the feature precision.
"""

from __future__ import annotations

import torch

# Smallest depth used in the perspective division (metres); points at or behind it are not "in front".
DEPTH_EPS = 1e-5


def project_points(points_xyz: torch.Tensor, ego2img: torch.Tensor, image_size: tuple[int, int]):
    """Projects points into every view.

    points_xyz [P, 3] (reference frame), ego2img [N, 4, 4], image_size (H, W) of the network input.
    Returns uv [N, P, 2] pixels (u along the width), depth [N, P] (camera z, metres; may be <= 0) and
    in_front [N, P] bool (depth > DEPTH_EPS). uv of points behind the camera is finite but meaningless;
    callers mask it with in_front. `image_size` is only part of the contract (callers test bounds).
    """
    del image_size  # bounds are the caller's choice (SFF tests only u, aggregation tests u and v)
    pts = points_xyz.float()
    mat = ego2img.float()
    ones = torch.ones_like(pts[:, :1])  # (P, 1)
    hom = torch.cat([pts, ones], dim=1)  # (P, 4)
    cam = torch.matmul(hom[None], mat.transpose(1, 2))  # (N, P, 4): u*z, v*z, z, 1
    depth = cam[..., 2]  # (N, P)
    uv = cam[..., :2] / depth.clamp_min(DEPTH_EPS)[..., None]  # (N, P, 2)
    return uv, depth, depth > DEPTH_EPS
