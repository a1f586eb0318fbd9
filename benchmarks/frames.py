"""Seeded random frames of the graphs' inputs at a config's full size (torch-free, so ONNX Runtime workers
can use them without loading torch's thread pools)."""

from __future__ import annotations

import numpy as np


def random_frame(cfg, radar_points: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A frame of the graphs' inputs with plausible geometry (points in range, cameras looking outward)."""
    rng = np.random.default_rng(seed)
    h, w = cfg.image_size
    p = cfg.max_radar_points
    n_valid = min(radar_points, p)
    pts = np.zeros((p, 7), np.float32)
    lo, hi = np.array(cfg.point_cloud_range[:3]), np.array(cfg.point_cloud_range[3:])
    pts[:n_valid, :3] = rng.uniform(lo * 0.8, hi * 0.8, (n_valid, 3))
    pts[:n_valid, 3] = rng.normal(5, 8, n_valid)
    pts[:n_valid, 4:6] = rng.normal(0, 3, (n_valid, 2))
    pts[:n_valid, 6] = rng.uniform(0, 0.5, n_valid)
    valid = np.zeros(p, bool)
    valid[:n_valid] = True
    ego2img = np.stack([_camera_matrix(cfg, yaw) for yaw in np.linspace(0, 2 * np.pi, cfg.num_cams, endpoint=False)])
    return {"images": rng.integers(0, 255, (cfg.num_cams, h, w, 3), dtype=np.uint8), "radar_points": pts,
            "radar_valid": valid, "ego2img": ego2img.astype(np.float32),
            "ego_delta": np.eye(4, dtype=np.float32), "dt": np.array([0.5], np.float32),
            "prev_exists": np.array([1.0], np.float32)}


def _camera_matrix(cfg, yaw: float) -> np.ndarray:
    """ego -> pixels of a camera at the origin looking along `yaw` (x forward, y left, z up ego frame)."""
    h, w = cfg.image_size
    f = 0.55 * w
    k = np.array([[f, 0, w / 2, 0], [0, f, h / 2, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    c, s = np.cos(yaw), np.sin(yaw)
    # camera axes (x right, y down, z forward) expressed in the ego frame
    fwd, right, down = np.array([c, s, 0]), np.array([s, -c, 0]), np.array([0, 0, -1])
    ego2cam = np.eye(4)
    ego2cam[:3, :3] = np.stack([right, down, fwd])
    return k @ ego2cam
