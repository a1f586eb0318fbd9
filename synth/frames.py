"""Graph-input frames without any recording: seeded arrays at a config's sizes, named as in sparc.spec.

- `random_frame(cfg, radar_points, seed)`: one frame at full size for the benchmarks (points anywhere in
  the range, the memory path on: `prev_exists = 1`, dt 0.5 s, no ego motion);
- `synthetic_frames(cfg, num_frames, seed)`: consecutive frames for the export tests (points on the
  ground around the car, the car driving 2.5 m forward per 0.5 s frame, the first frame a scene start).

Both look through `camera_ring`: cameras yawed evenly around the car, looking outwards. Torch-free
(ONNX Runtime workers use these without loading torch's thread pools). For frames read from a real or
generated recording and preprocessed like the runtime does, see `sparc.export.frames.recording_frames`.
"""

from __future__ import annotations

import numpy as np

from sparc.runtime.preprocess.radar_order import radar_indices

# Ego -> camera axes (x right, y down, z forward) of a camera looking along the ego's x axis.
_EGO_TO_CAM_AXES = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], float)


def camera_ring(n: int, h: int, w: int, focal: float | None = None, height: float = 1.5) -> np.ndarray:
    """ego2img [n, 4, 4] float32 of n pinhole cameras at `height` m, camera i yawed by 2 pi i / n.

    `focal` defaults to a 70 degree horizontal field of view."""
    f = w / (2 * np.tan(np.radians(35))) if focal is None else focal
    k = np.array([[f, 0, w / 2, 0], [0, f, h / 2, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    out = []
    for i in range(n):
        yaw = 2 * np.pi * i / n
        c, s = np.cos(yaw), np.sin(yaw)
        ego2cam = np.eye(4)
        ego2cam[:3, :3] = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])  # rotate ego by -yaw
        ego2cam[2, 3] = -height
        out.append(k @ _EGO_TO_CAM_AXES @ ego2cam)
    return np.stack(out).astype(np.float32)


def random_frame(cfg, radar_points: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A frame of the graphs' inputs with plausible geometry (points in range, cameras looking outward);
    `radar_points` of the `cfg.max_radar_points` slots are valid."""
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
    return {
        "images": rng.integers(0, 255, (cfg.num_cams, h, w, 3), dtype=np.uint8),
        "radar_points": pts,
        "radar_valid": valid,
        **radar_indices(cfg, pts, valid),  # the radar encoder's int32 index inputs
        "ego2img": camera_ring(cfg.num_cams, h, w, focal=0.55 * w, height=0.0),
        "ego_delta": np.eye(4, dtype=np.float32),
        "dt": np.array([0.5], np.float32),
        "prev_exists": np.array([1.0], np.float32),
    }


def synthetic_frames(cfg, num_frames: int = 3, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """Plausible consecutive frames without files (for tests): a ring of cameras looking outwards, radar
    points on the ground around the car, the car driving forward 2.5 m per 0.5 s frame."""
    rng = np.random.default_rng(seed)
    (h, w), n, p = cfg.image_size, cfg.num_cams, cfg.max_radar_points
    frames = []
    for i in range(num_frames):
        pts = np.zeros((p, 7), np.float32)
        m = int(p * 0.6)
        r, az = rng.uniform(3, 50, m), rng.uniform(-np.pi, np.pi, m)
        pts[:m, 0], pts[:m, 1], pts[:m, 2] = r * np.cos(az), r * np.sin(az), rng.uniform(-1, 2, m)
        pts[:m, 3:6] = rng.normal(0, [1, 3, 3], (m, 3))
        pts[:m, 6] = rng.choice([0.0, 0.08, 0.15, 0.23, 0.3, 0.38], m)
        delta = np.eye(4, dtype=np.float32)
        delta[0, 3] = -2.5 if i else 0.0
        frames.append(
            {
                "images": rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8),
                "ego2img": camera_ring(n, h, w),
                "radar_points": pts,
                "radar_valid": np.arange(p) < m,
                **radar_indices(cfg, pts, np.arange(p) < m),  # the radar encoder's int32 index inputs
                "ego_delta": delta,
                "dt": np.array([0.5 if i else 0.0], np.float32),
                "prev_exists": np.array([1.0 if i else 0.0], np.float32),
            }
        )
    return frames
