"""The textured camera style (`--style textured`): images with natural-image statistics for training.

The flat style (render.py) paints sky, ground and one colour per class. This one draws, with the same
calibration (boxes project onto their pixels exactly as in the flat style):
- ground: a per-scene texture atlas in road coordinates (arc length s, lateral offset), sampled per pixel
  through each camera's ground-plane rays, so asphalt noise (1/f, seamless), lane markings, kerbs,
  sidewalk slabs and verges move with the road in perspective; a coarser copy far away (no shimmer),
  haze towards the horizon, the shadows of boxes along the sun direction;
- sky: a gradient from zenith to horizon colour with a panoramic cloud layer fixed to the world;
- objects and scenery (buildings, walls, poles, trees: world.PROP_CLASSES): each visible face shaded by its
  normal against the scene's sun, per-instance colours, darker bottoms/wheels, windows and lights for
  vehicles, clothes and heads for pedestrians, bands for cones;
- camera: per-scene exposure, gamma and white balance with a per-frame drift, vignetting, a mild
  Gaussian blur, rendering at half resolution and a linear upsampling (optics), then sensor noise at full
  resolution.
Everything is drawn at half resolution with OpenCV polygons and vectorised numpy; deterministic per seed.

It also measures occlusion: each keyframe's id buffer gives, per actor, the visible fraction of its
silhouette over all cameras (tables.py turns it into the visibility token and num_lidar_pts).

Cost (measured on the dev machine, 2 shared cores): one 1600x900 image about 40 ms to render and 14 ms
to encode as JPEG (on the writer's thread pool); one keyframe interval of a recording (6 cameras x 6
images at 12 Hz, 5 radars x ~6.5 sweeps, LIDAR_TOP, the tables) about 2.5 s in this style against 1.0 s
in the flat style, so a 40-scene x 20-frame training recording takes about 30 minutes.
`python -m sparc.synth.texture` prints the per-image render time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from sparc.synth.render import _CLIP_D, _CLIP_N, _clip_polygon, _silhouette
from sparc.synth.world import (
    CAMERAS,
    IMAGE_H,
    IMAGE_W,
    LANE_LINES,
    SHOULDERS,
    SIDEWALKS,
    Actor,
    ActorStates,
    Mount,
    ScenePlan,
    box_corners,
    world_to_sensor,
)

_HW, _HH = IMAGE_W // 2, IMAGE_H // 2  # rendering resolution
CAMERA_INDEX = {m.channel: i for i, m in enumerate(CAMERAS)}
_ATLAS_RES, _ATLAS_PERIOD, _ATLAS_LAT = 0.05, 24.0, 60.0  # m per texel, along-road period, +- lateral
_MAX_GROUND = 300.0  # metres; farther ground rays are haze
# Box faces as (bottom-left, bottom-right, top-right, top-left) corner indices (world.box_corners order):
# side faces run front (a = 0) to back (a = 1); b is the height fraction. Outward normals in the box frame.
_SIDE_FACES = {
    "front": ((1, 3, 2, 0), (1.0, 0.0)),
    "back": ((7, 5, 4, 6), (-1.0, 0.0)),
    "left": ((1, 5, 4, 0), (0.0, 1.0)),
    "right": ((3, 7, 6, 2), (0.0, -1.0)),
}
_TOP = (0, 2, 6, 4)


@dataclass(frozen=True)
class SceneLook:
    """Per-scene lighting and camera settings."""

    sun: np.ndarray  # (3,) unit vector towards the sun, global
    ambient: float
    sky_top: np.ndarray  # BGR float
    sky_horizon: np.ndarray
    haze: float  # metres of the haze's e-folding distance
    exposure: float
    gamma: float
    white_balance: np.ndarray  # (3,) BGR gains
    noise_sigma: float
    blur_sigma: float


def scene_look(plan: ScenePlan) -> SceneLook:
    rng = np.random.default_rng([plan.seed, plan.index, 11])
    elev = math.radians(rng.uniform(12.0, 65.0))
    az = rng.uniform(-math.pi, math.pi)
    sun = np.array([math.cos(elev) * math.cos(az), math.cos(elev) * math.sin(az), math.sin(elev)])
    kind = rng.random()
    if kind < 0.55:  # clear
        top, hor = (rng.uniform(170, 230), rng.uniform(110, 150), rng.uniform(40, 90)), (235, 215, 190)
    elif kind < 0.85:  # overcast
        g = rng.uniform(150, 215)
        top, hor = (g + 5, g, g - 5), (g + 25, g + 25, g + 20)
    else:  # low sun
        top, hor = (rng.uniform(150, 200), rng.uniform(110, 140), rng.uniform(70, 110)), (170, 200, 235)
    return SceneLook(
        sun,
        float(rng.uniform(0.35, 0.6) if kind < 0.55 else rng.uniform(0.6, 0.8)),
        np.array(top, np.float32),
        np.clip(np.array(hor, np.float32) + rng.normal(0, 8, 3), 0, 255).astype(np.float32),
        float(rng.uniform(150.0, 600.0)),
        float(rng.uniform(0.75, 1.25)),
        float(rng.uniform(0.85, 1.2)),
        rng.uniform(0.9, 1.1, 3).astype(np.float32),
        float(rng.uniform(1.5, 5.0)),
        float(rng.uniform(0.3, 1.0)),
    )


def _pink_noise(rng: np.random.Generator, shape: tuple[int, int], beta: float = 1.0) -> np.ndarray:
    """Seamless (periodic) noise with a 1/f^beta amplitude spectrum, zero mean, unit std, float32."""
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.rfftfreq(shape[1])[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    f[0, 0] = 1.0
    spec = (rng.normal(size=f.shape) + 1j * rng.normal(size=f.shape)) / f**beta
    spec[0, 0] = 0.0
    out = np.fft.irfft2(spec, s=shape).astype(np.float32)
    return out / (out.std() + 1e-6)


def ground_atlas(plan: ScenePlan) -> tuple[np.ndarray, np.ndarray]:
    """The ground texture in road coordinates (rows: arc length mod 24 m, columns: lateral -60..60 m) as
    uint8 BGR, and a blurred copy for far ground."""
    rng = np.random.default_rng([plan.seed, plan.index, 12])
    rows, cols = int(_ATLAS_PERIOD / _ATLAS_RES), int(2 * _ATLAS_LAT / _ATLAS_RES)
    lat = (np.arange(cols, dtype=np.float32) + 0.5) * _ATLAS_RES - _ATLAS_LAT  # (cols,)
    along = (np.arange(rows, dtype=np.float32) + 0.5) * _ATLAS_RES  # (rows,)
    tone = rng.uniform(60.0, 110.0)
    asphalt = np.array([tone, tone, tone * rng.uniform(0.95, 1.05)], np.float32)
    concrete = np.array([rng.uniform(140, 185)] * 3, np.float32) * rng.uniform(0.95, 1.05, 3).astype(
        np.float32
    )
    verge = np.array([rng.uniform(40, 80), rng.uniform(90, 130), rng.uniform(70, 120)], np.float32)
    base = np.empty((cols, 3), np.float32)
    road = (lat >= SHOULDERS[0][0]) & (lat <= SHOULDERS[1][1])
    walk = ((lat >= SIDEWALKS[0][0]) & (lat < SHOULDERS[0][0])) | (
        (lat > SHOULDERS[1][1]) & (lat <= SIDEWALKS[1][1])
    )
    base[:] = verge
    base[road] = asphalt
    base[(lat >= SHOULDERS[0][0]) & (lat < LANE_LINES[0])] = asphalt * 0.92
    base[(lat > LANE_LINES[-1]) & (lat <= SHOULDERS[1][1])] = asphalt * 0.92
    base[walk] = concrete
    img = np.repeat(base[None], rows, axis=0)  # (rows, cols, 3)
    fine = _pink_noise(rng, (rows, cols), 0.6)
    coarse = _pink_noise(rng, (rows, cols), 1.4)
    amp = np.where(road, 0.10, np.where(walk, 0.06, 0.18)).astype(np.float32)[None, :]
    img *= (1.0 + amp * fine + 0.6 * amp * coarse)[..., None]
    # Sidewalk slab seams every 1.5 m and kerbs at the road edges.
    seam = (np.abs(((along + 0.75) % 1.5) - 0.75) < 0.03)[:, None] & walk[None, :]
    img[seam] *= 0.75
    for edge in (SHOULDERS[0][0], SHOULDERS[1][1]):
        img[:, np.abs(lat - edge) < 0.15] = concrete * 1.15
    # Lane markings: solid edge lines, a double centre line, dashed lane lines (4 m on, 8 m off).
    white = np.array([225, 230, 232], np.float32)
    wear = np.clip(0.85 + 0.25 * fine, 0.4, 1.0)[..., None]
    dash = ((along % 12.0) < 4.0)[:, None]
    for x in LANE_LINES:
        if x in (LANE_LINES[0], LANE_LINES[-1]):
            mask = np.broadcast_to((np.abs(lat - x) < 0.08)[None, :], img.shape[:2])
        elif x == 1.75:
            mask = np.broadcast_to((np.abs(np.abs(lat - x) - 0.12) < 0.06)[None, :], img.shape[:2])
        else:
            mask = (np.abs(lat - x) < 0.07)[None, :] & dash
        img[mask] = (white * wear + img * (1 - wear))[mask]
    img = np.clip(img, 0, 255).astype(np.uint8)
    far = cv2.GaussianBlur(img, (0, 0), 6.0)
    return img, far


@dataclass(frozen=True)
class _Rays:
    """A camera's ground-plane hits in the ego frame (half resolution) and its sky directions."""

    horizon: int  # first ground row
    gx: np.ndarray  # (rows, W) ego x of each ground pixel
    gy: np.ndarray
    dist: np.ndarray  # (rows, W) metres along the ray
    sky_az: np.ndarray  # (horizon, W) azimuth in the ego frame
    sky_el: np.ndarray  # (horizon, W) elevation


def half_res_camera_matrix(mount: Mount) -> np.ndarray:
    """The intrinsics of the half-resolution raster (pixel centres: u_half = (u + 0.5) / 2 - 0.5)."""
    fx, fy, cx, cy = mount.intrinsic
    return np.array(
        [[fx / 2, 0.0, (cx + 0.5) / 2 - 0.5], [0.0, fy / 2, (cy + 0.5) / 2 - 0.5], [0.0, 0.0, 1.0]]
    )


@lru_cache(maxsize=16)
def _rays(mount: Mount) -> _Rays:
    k = half_res_camera_matrix(mount)
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    horizon = int(math.floor(cy)) + 1
    u = np.arange(_HW, dtype=np.float64)
    v = np.arange(horizon, _HH, dtype=np.float64)
    dx = ((u - cx) / fx)[None, :].repeat(len(v), 0)
    dy = ((v - cy) / fy)[:, None].repeat(_HW, 1)
    h = mount.translation[2]
    t = h / np.maximum(dy, 1e-6)
    cam = np.stack([dx * t, np.full_like(dx, h), t], axis=-1)  # (rows, W, 3) camera frame
    ego = cam @ mount.rotation.T + np.array(mount.translation)
    dist = np.linalg.norm(cam, axis=-1)
    vs = np.arange(horizon, dtype=np.float64)
    ray = np.stack(
        [((u - cx) / fx)[None, :].repeat(horizon, 0), ((vs - cy) / fy)[:, None].repeat(_HW, 1)], axis=-1
    )
    ray = np.concatenate([ray, np.ones(ray.shape[:2] + (1,))], axis=-1) @ mount.rotation.T
    az = np.arctan2(ray[..., 1], ray[..., 0])
    el = np.arctan2(ray[..., 2], np.hypot(ray[..., 0], ray[..., 1]))
    f32 = np.float32
    return _Rays(
        horizon,
        ego[..., 0].astype(f32),
        ego[..., 1].astype(f32),
        dist.astype(f32),
        az.astype(f32),
        el.astype(f32),
    )


# ---------------------------------------------------------------- object appearance

_CAR_COLOURS = (
    (235, 235, 235), (25, 25, 25), (170, 170, 165), (110, 110, 110), (120, 60, 20), (30, 30, 160),
    (40, 80, 40), (200, 200, 215), (60, 40, 30), (20, 120, 200),
)  # fmt: skip
_CLOTHES = (
    (30, 30, 30),
    (120, 60, 20),
    (40, 40, 120),
    (200, 200, 200),
    (60, 90, 60),
    (90, 70, 140),
    (50, 50, 90),
)
_SKIN = ((150, 170, 220), (90, 120, 170), (60, 80, 120))
_BUILDING = (
    (180, 190, 200),
    (140, 150, 160),
    (70, 90, 150),
    (200, 210, 215),
    (110, 120, 130),
    (150, 170, 190),
)


def _parts(actor: Actor, rng: np.random.Generator) -> dict[str, list[tuple]]:
    """Per face kind ("side", "front", "back", "top"): (a0, a1, b0, b1, BGR, lit) quads, painted in order.
    a runs front to back (0..1) on the sides and right to left on front/back faces; b is height."""
    name = actor.cls.detection_name
    body = np.array(actor.cls.colour, np.float32)
    glass = (60, 50, 45)
    dark = (28, 28, 30)
    full = (0.0, 1.0, 0.0, 1.0)
    if name in ("car", "truck", "bus", "trailer", "construction_vehicle"):
        if name == "car":
            body = _CAR_COLOURS[int(rng.integers(len(_CAR_COLOURS)))]
        elif name == "construction_vehicle":
            body = ((0, 180, 230), (0, 140, 240), (40, 200, 220))[int(rng.integers(3))]
        elif name == "bus":
            body = ((40, 40, 200), (230, 230, 230), (160, 90, 20), (0, 190, 240))[int(rng.integers(4))]
        else:
            body = ((230, 230, 230), (190, 190, 185), (40, 50, 150), (150, 100, 50), (60, 60, 60))[
                int(rng.integers(5))
            ]
        body = tuple(float(np.clip(c * rng.uniform(0.85, 1.1), 0, 255)) for c in body)
        low = 0.28 if name == "trailer" else 0.2
        side = [(*full, body, True), (0.0, 1.0, 0.0, low, dark, True)]
        end = [(*full, body, True), (0.0, 1.0, 0.0, low * 0.8, dark, True)]
        if name == "car":
            side.append((0.2, 0.78, 0.6, 0.88, glass, False))
            front = end + [(0.08, 0.92, 0.62, 0.9, glass, False), (0.05, 0.2, 0.38, 0.48, (220, 240, 250), False),
                           (0.8, 0.95, 0.38, 0.48, (220, 240, 250), False)]  # fmt: skip
            back = end + [(0.1, 0.9, 0.62, 0.88, glass, False), (0.05, 0.22, 0.4, 0.5, (30, 30, 200), False),
                          (0.78, 0.95, 0.4, 0.5, (30, 30, 200), False)]  # fmt: skip
        elif name == "bus":
            side.append((0.04, 0.96, 0.45, 0.85, glass, False))
            front = end + [(0.05, 0.95, 0.35, 0.9, glass, False)]
            back = end + [(0.15, 0.85, 0.6, 0.85, glass, False)]
        elif name == "trailer":
            front, back = end, end + [(0.46, 0.54, low, 1.0, tuple(0.8 * c for c in body), True)]
        else:  # a cab in front of a cargo box / a machine
            cab = 0.22 if name == "truck" else 0.38
            cargo = ((215, 215, 215), (160, 160, 160), (60, 90, 150))[int(rng.integers(3))]
            if name == "truck":
                side.append((cab + 0.02, 1.0, low, 1.0, cargo, True))
            side.append((0.02, cab - 0.04, 0.55, 0.88, glass, False))
            front = end + [(0.08, 0.92, 0.55, 0.88, glass, False)]
            back = end + ([(0.0, 1.0, low, 1.0, cargo, True)] if name == "truck" else [])
        return {"side": side, "front": front, "back": back, "top": [(*full, body, True)]}
    if name in ("pedestrian", "bicycle", "motorcycle"):
        shirt = _CLOTHES[int(rng.integers(len(_CLOTHES)))]
        trousers = _CLOTHES[int(rng.integers(len(_CLOTHES)))]
        skin = _SKIN[int(rng.integers(len(_SKIN)))]
        if name == "pedestrian":
            q = [(0.15, 0.85, 0.0, 0.47, trousers, True), (0.0, 1.0, 0.47, 0.86, shirt, True),
                 (0.2, 0.8, 0.86, 1.0, skin, True)]  # fmt: skip
            return {"side": q, "front": q, "back": q, "top": [(0.2, 0.8, 0.2, 0.8, skin, True)]}
        frame = ((30, 30, 30), (40, 40, 170), (150, 60, 20), (160, 160, 160))[int(rng.integers(4))]
        rider = abs(actor.speed) > 0.2
        side = [(0.0, 1.0, 0.0, 0.3, dark, True), (0.0, 1.0, 0.3, 0.55, frame, True)]
        if rider:
            side += [(0.3, 0.75, 0.55, 0.88, shirt, True), (0.4, 0.65, 0.88, 1.0, skin, True)]
        end = [(0.3, 0.7, 0.0, 0.55, frame, True)] + (
            [(0.0, 1.0, 0.55, 0.88, shirt, True), (0.3, 0.7, 0.88, 1.0, skin, True)] if rider else []
        )
        return {
            "side": side,
            "front": end,
            "back": end,
            "top": [(0.3, 0.7, 0.3, 0.7, shirt if rider else frame, True)],
        }
    if name == "traffic_cone":
        orange = (float(rng.uniform(0, 40)), float(rng.uniform(90, 140)), 245.0)
        q = [(0.0, 1.0, 0.0, 0.07, dark, True), (0.15, 0.85, 0.07, 1.0, orange, True),
             (0.2, 0.8, 0.5, 0.68, (235, 235, 235), True)]  # fmt: skip
        return {"side": q, "front": q, "back": q, "top": [(0.3, 0.7, 0.3, 0.7, orange, True)]}
    if name == "barrier":
        if rng.random() < 0.5:  # concrete
            g = float(rng.uniform(150, 200))
            q = [(*full, (g, g, g * 1.02), True), (0.0, 1.0, 0.0, 0.15, (g * 0.6,) * 3, True)]
        else:  # plastic, red and white
            q = [(*full, (40, 40, 210), True), (0.0, 1.0, 0.45, 0.7, (235, 235, 235), True)]
        return {"side": q, "front": q, "back": q, "top": [(*full, q[0][4], True)]}
    # scenery props
    if name == "building":
        wall = np.array(_BUILDING[int(rng.integers(len(_BUILDING)))], np.float32) * rng.uniform(0.85, 1.1)
        floors = max(1, int(actor.dims[2] / 3.2))
        side = [(*full, tuple(wall), True)]
        for f in range(floors):
            b0 = (f + 0.35) / floors
            side.append((0.05, 0.95, b0, b0 + 0.45 / floors, (70, 60, 55), False))
        return {"side": side, "front": side, "back": side, "top": [(*full, tuple(wall * 0.8), True)]}
    if name == "tree":
        trunk, leaves = (
            (40, 60, 90),
            (float(rng.uniform(20, 60)), float(rng.uniform(80, 130)), float(rng.uniform(30, 70))),
        )
        q = [(0.35, 0.65, 0.0, 0.45, trunk, True), (-1.2, 2.2, 0.4, 1.0, leaves, True)]
        return {"side": q, "front": q, "back": q, "top": []}
    g = tuple(float(c) for c in body * rng.uniform(0.85, 1.1))
    q = [(*full, g, True)]
    return {"side": q, "front": q, "back": q, "top": [(*full, g, True)]}


# ---------------------------------------------------------------- the renderer


class TexturedRenderer:
    """Renders one scene's cameras in the textured style; `render(mount, t, rng, visibility)`."""

    def __init__(self, plan: ScenePlan, noise_bank: np.ndarray | None = None) -> None:
        self.plan = plan
        self.look = scene_look(plan)
        self.atlas, self.atlas_far = ground_atlas(plan)
        rng = np.random.default_rng([plan.seed, plan.index, 13])
        clouds = _pink_noise(rng, (_HH, 6 * _HW // 2), 1.6)
        self.clouds = np.clip(clouds * rng.uniform(0.0, 0.35) + 0.0, -1.0, 1.0).astype(np.float32)
        self.cache: dict[str, tuple] = {}
        self.everything = (*plan.actors, *plan.props)
        self.parts = [
            _parts(a, np.random.default_rng([plan.seed, plan.index, 14, a.look])) for a in self.everything
        ]
        self.noise = noise_bank if noise_bank is not None else make_noise_bank()

    def _mount_cache(self, mount: Mount) -> _Rays:
        return _rays(mount)

    def _background(self, mount: Mount, t: float, shadows: np.ndarray) -> np.ndarray:
        """Float32 BGR (half resolution) sky and ground (with the shadows mask, uint8) before objects."""
        rays, plan = self._mount_cache(mount), self.plan
        sky, a, b, c = self._camera_cache(mount, rays)
        img = np.empty((_HH, _HW, 3), np.float32)
        img[: rays.horizon] = sky
        # Ground: the atlas at each ray's road coordinates (the ego frame is the road frame at s_ego, so
        # the lateral offset and the arc length from the ego are fixed per camera and scene).
        mx, my_base = self._road_maps(mount, rays)
        rows = np.float32(self.atlas.shape[0])
        my = (my_base + np.float32((plan.ego_speed * t) % _ATLAS_PERIOD / _ATLAS_RES)) % rows
        near = cv2.remap(self.atlas, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        far = cv2.remap(self.atlas_far, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        shade = 1.0 - (0.45 / 255.0) * shadows[rays.horizon :].astype(np.float32)
        ground = (near * a + far * b) * shade[..., None] + c
        img[rays.horizon :] = ground
        return img

    def _road_maps(self, mount: Mount, rays: _Rays) -> tuple[np.ndarray, np.ndarray]:
        """Atlas column (lateral) and row offset (arc length from the ego) of each ground ray."""
        key = "road:" + mount.channel
        if key not in self.cache:
            k = self.plan.road.curvature
            x, y = rays.gx.astype(np.float64), rays.gy.astype(np.float64)
            if abs(k) < 1e-6:
                along, lat = x, y
            else:
                r = 1.0 / k
                lat = r - np.sign(r) * np.hypot(x, r - y)
                along = np.arctan2(x, np.abs(r - y)) * abs(r)
            mx = (np.clip(lat, -_ATLAS_LAT + 0.1, _ATLAS_LAT - 0.1) + _ATLAS_LAT) / _ATLAS_RES - 0.5
            my = (along % _ATLAS_PERIOD) / _ATLAS_RES - 0.5
            self.cache[key] = (mx.astype(np.float32), my.astype(np.float32))
        return self.cache[key]

    def _camera_cache(self, mount: Mount, rays: _Rays):
        """Per camera: the sky (clouds fixed to the camera) and the ground's near/far/haze weights."""
        if mount.channel not in self.cache:
            look = self.look
            el = rays.sky_el
            w = np.clip(el / 0.5, 0.0, 1.0)[..., None] ** 0.7
            sky = look.sky_horizon * (1 - w) + look.sky_top * w
            cam = CAMERA_INDEX.get(mount.channel, 0)
            h, wd = self.clouds.shape
            cloud = np.roll(self.clouds, -cam * wd // 6, axis=1)[: rays.horizon, :_HW]
            cloud = cv2.resize(np.clip(cloud, 0, 1), (_HW, rays.horizon))[..., None]
            cloud *= np.clip(el / 0.05, 0, 1)[..., None]  # no clouds at the horizon line
            sky = sky * (1 - cloud) + np.float32(235.0) * cloud
            wf = np.clip((rays.dist - 12.0) / 35.0, 0.0, 1.0)[..., None]
            lit = look.ambient + (1 - look.ambient) * max(0.0, float(look.sun[2]))
            haze = 1.0 - np.exp(-np.minimum(rays.dist, _MAX_GROUND) / np.float32(look.haze))
            haze = np.where(rays.dist >= _MAX_GROUND, 1.0, haze)[..., None]
            a = ((1 - wf) * (1 - haze) * lit).astype(np.float32)
            b = (wf * (1 - haze) * lit).astype(np.float32)
            c = (haze * look.sky_horizon).astype(np.float32)
            self.cache[mount.channel] = (sky.astype(np.float32), a, b, c)
        return self.cache[mount.channel]

    def _shadow_mask(self, corners_world: np.ndarray, rot, trans, k) -> np.ndarray:
        """uint8 mask (half resolution) of the boxes' shadows on the ground along the sun direction."""
        mask = np.zeros((_HH, _HW), np.uint8)
        sun = self.look.sun
        pts = corners_world - corners_world[..., 2:3] / sun[2] * sun  # (N, 8, 3) on z = 0
        for poly in pts:
            hull = cv2.convexHull(poly[:, :2].astype(np.float32)).reshape(-1, 2)
            cam = np.concatenate([hull, np.zeros((len(hull), 1), np.float32)], 1) @ rot.T + trans
            self._fill(mask, cam, 255, k)
        return mask

    @staticmethod
    def _fill(img: np.ndarray, poly_cam: np.ndarray, colour, k: np.ndarray) -> None:
        inside = poly_cam @ _CLIP_N.T >= _CLIP_D  # (m, planes)
        if not inside.any(axis=0).all():
            return  # every vertex outside one plane
        if not inside.all():
            planes = np.flatnonzero(~inside.all(axis=0)).tolist()
            clipped = _clip_polygon([tuple(p) for p in poly_cam.tolist()], planes)
            if len(clipped) < 3:
                return
            poly_cam = np.array(clipped)
        pts = poly_cam @ k.T
        px = np.round(pts[:, :2] / pts[:, 2:3] * 16.0).astype(np.int32)
        cv2.fillConvexPoly(img, px, colour, lineType=cv2.LINE_8, shift=4)

    def render(
        self, mount: Mount, t: float, rng: np.random.Generator, visibility: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """(BGR uint8 IMAGE_H x IMAGE_W image, per actor (visible px, silhouette px) at half res or None)."""
        plan, look = self.plan, self.look
        k = half_res_camera_matrix(mount)
        rot, trans = world_to_sensor(plan, mount, t)
        st = plan.states(t)
        props = plan.prop_states()
        n_act = len(plan.actors)
        centres = np.concatenate([st.centres, props.centres])
        yaws = np.concatenate([st.yaws, props.yaws])
        allst = ActorStates(centres, yaws, np.zeros_like(centres), np.concatenate([st.sizes, props.sizes]))
        corners_w = box_corners(allst)  # (M, 8, 3) global
        corners = corners_w @ rot.T + trans  # camera frame
        inside = corners @ _CLIP_N.T >= _CLIP_D  # (M, 8, planes)
        visible = ~np.any(np.all(~inside, axis=1), axis=1)
        cam_pos = -rot.T @ trans
        shadows = self._shadow_mask(corners_w[visible], rot, trans, k)
        img = self._background(mount, t, shadows)
        img = np.clip(img, 0, 255).astype(np.uint8)
        ids = np.zeros((_HH, _HW), np.uint8) if visibility else None
        depth = np.linalg.norm(centres @ rot.T + trans, axis=1)
        sun = look.sun
        for i in np.argsort(-depth, kind="stable"):
            if not visible[i]:
                continue
            cos, sin = math.cos(yaws[i]), math.sin(yaws[i])
            cw = corners_w[i]
            faces = []
            for name, (quad, (nx, ny)) in _SIDE_FACES.items():
                n = np.array([nx * cos - ny * sin, nx * sin + ny * cos, 0.0])
                centre = cw[list(quad)].mean(0)
                if n @ (cam_pos - centre) > 0:
                    faces.append((name, quad, n))
            if cam_pos[2] > cw[0, 2]:
                faces.append(("top", _TOP, np.array([0.0, 0.0, 1.0])))
            parts = self.parts[i]
            tiny = k[0, 0] * max(allst.sizes[i]) / max(depth[i], 1e-3) < 10.0  # pixels: body colour only
            for name, quad, n in faces:
                shade = look.ambient + (1 - look.ambient) * max(0.0, float(n @ sun))
                bl, br, tr, tl = (corners[i, j] for j in quad)
                ea, eb = br - bl, tl - bl
                quads = parts["side" if name in ("left", "right") else name]
                for a0, a1, b0, b1, colour, lit in quads[:1] if tiny else quads:
                    poly = np.stack([bl + a0 * ea + b0 * eb, bl + a1 * ea + b0 * eb, bl + a1 * ea + b1 * eb,
                                     bl + a0 * ea + b1 * eb])  # fmt: skip
                    f = shade if lit else 0.6 + 0.4 * shade
                    self._fill(img, poly, tuple(float(min(255.0, c * f)) for c in colour), k)
            if ids is not None:
                hull = _silhouette(corners[i], inside[i], k)
                if hull is not None:
                    cv2.fillConvexPoly(
                        ids, hull, int(i + 1) if i < n_act else 255, lineType=cv2.LINE_8, shift=4
                    )
        vis = None
        if ids is not None:
            counts = np.bincount(ids.ravel(), minlength=256)
            vis = np.zeros((n_act, 2))
            rect = np.array([[0, 0], [_HW, 0], [_HW, _HH], [0, _HH]], np.float32)
            for i in range(n_act):
                if not visible[i]:
                    continue
                hull = _silhouette(corners[i], inside[i], k)
                if hull is None:
                    continue
                area, _ = cv2.intersectConvexConvex(hull.reshape(-1, 2).astype(np.float32) / 16.0, rect)
                vis[i] = (counts[i + 1], area)
        return self._camera(mount, img, rng), vis

    def _camera(self, mount: Mount, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Exposure, gamma, white balance, vignetting, blur, upsampling and sensor noise."""
        look = self.look
        gain = (
            look.exposure * math.exp(rng.normal(0.0, 0.05)) * look.white_balance * rng.uniform(0.97, 1.03, 3)
        )
        v = np.arange(256, dtype=np.float64)[:, None] / 255.0
        lut = np.clip(255.0 * np.power(np.clip(v * gain[None, :], 0, 1), look.gamma), 0, 255).astype(np.uint8)
        img = cv2.LUT(img, lut.reshape(256, 1, 3))
        img = cv2.multiply(img, _vignette(), scale=1.0 / 255.0)
        sigma = look.blur_sigma * rng.uniform(0.7, 1.3)
        img = cv2.GaussianBlur(img, (0, 0), sigma)
        img = cv2.resize(img, (IMAGE_W, IMAGE_H), interpolation=cv2.INTER_LINEAR)
        pos, neg = self.noise
        level = min(pos.shape[0] - 1, int(look.noise_sigma / 1.5))
        dy, dx = int(rng.integers(0, pos.shape[1] - IMAGE_H)), int(rng.integers(0, pos.shape[2] - IMAGE_W))
        img = cv2.add(img, pos[level, dy : dy + IMAGE_H, dx : dx + IMAGE_W])
        return cv2.subtract(img, neg[level, dy : dy + IMAGE_H, dx : dx + IMAGE_W])


@lru_cache(maxsize=1)
def _vignette() -> np.ndarray:
    yy, xx = np.mgrid[0:_HH, 0:_HW].astype(np.float32)
    r2 = ((xx - _HW / 2) / (_HW / 2)) ** 2 + ((yy - _HH / 2) / (_HW / 2)) ** 2
    vig = np.clip(255.0 * (1.0 - 0.22 * r2), 0, 255).astype(np.uint8)
    return cv2.merge([vig, vig, vig])


@lru_cache(maxsize=1)
def make_noise_bank(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Sensor noise to crop from: (levels, H + 64, W + 64, 3) uint8 positive and negative parts of
    Gaussian noise with sigma 1.5, 3.0 and 4.5 (grey levels)."""
    rng = np.random.default_rng([seed, 99])
    base = rng.standard_normal((IMAGE_H + 64, IMAGE_W + 64, 3), dtype=np.float32)
    pos, neg = [], []
    for sigma in (1.5, 3.0, 4.5):
        n = np.rint(base * sigma)
        pos.append(np.clip(n, 0, 255).astype(np.uint8))
        neg.append(np.clip(-n, 0, 255).astype(np.uint8))
    return np.stack(pos), np.stack(neg)


if __name__ == "__main__":
    import time

    from sparc.synth.world import plan_scene

    plan = plan_scene(0, 0, "timing", 10, layout="random")
    start = time.perf_counter()
    r = TexturedRenderer(plan)
    setup = time.perf_counter() - start
    start = time.perf_counter()
    n = 0
    for t in (0.0, 0.5, 1.0):
        for cam in CAMERAS:
            r.render(cam, t, np.random.default_rng(n), visibility=True)
            n += 1
    print(f"setup {setup * 1e3:.0f} ms, {(time.perf_counter() - start) / n * 1e3:.1f} ms per image")
