"""The textured camera style (`--style textured`): images with natural-image statistics for training.

The flat style (render.py) paints sky, ground and flat silhouettes. This one draws, with the same
calibration (boxes project onto their pixels exactly as in the flat style):
- ground: a per-scene texture atlas in road coordinates (arc length s, lateral offset), sampled per pixel
  through each camera's rays onto the ground plane, so asphalt noise (1/f, seamless), lane markings,
  kerbs, sidewalk slabs and verges move with the road in perspective; a coarser copy far away (no
  shimmer), haze towards the horizon, the shadows of boxes along the sun direction. It is drawn for the
  plane-aligned camera (cached per camera and scene) and warped by the rotation homography of the ego's
  body pitch and roll, so the horizon moves;
- sky: a gradient from zenith to horizon colour with a panoramic cloud layer fixed to the world;
- objects, scenery and clutter (world.PROP_CLASSES): each visible face shaded by its normal against the
  scene's sun, painted as paint.py lays out its parts (every colour and body texture drawn per object
  from the bank all classes share; the class decides only the layout of the parts);
- camera: per-scene exposure, gamma and white balance with a per-frame drift, vignetting, a mild
  Gaussian blur, rendering at half resolution and a linear upsampling (optics), then sensor noise at full
  resolution.
Everything is drawn at half resolution with OpenCV polygons and vectorised numpy; deterministic per seed.

It also measures occlusion: each keyframe's id buffer gives, per actor, the visible fraction of its
silhouette over all cameras (tables.py turns it into the visibility token).

Cost: a keyframe interval of a recording (6 cameras x 6 images at 12 Hz, 5 radars x ~6.5 sweeps, the
lidar ray-cast, the tables) takes about 4 times as long in this style as in the flat one (measured with
randomisation on, 2 cores under load: 8.5 s against 2.2 s).
`python -m sparc.synth.texture` prints the per-image render time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from sparc.synth.noise import add_noise, exposure, make_noise_bank
from sparc.synth.paint import object_parts
from sparc.synth.render import _CLIP_D, _CLIP_N, _clip_polygon, _silhouette, all_states, visible_fractions
from sparc.synth.world import (
    CAMERAS,
    IMAGE_H,
    IMAGE_W,
    LANE_LINES,
    SHOULDERS,
    SIDEWALKS,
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
    """A camera's rays (half resolution) in the plane-aligned ego frame, where the ground is z = 0."""

    ground: np.ndarray  # (H, W) bool: the ray hits the ground
    first_ground_row: int  # no ground pixel above this row
    gx: np.ndarray  # (H, W) ego x of each ground hit (0 on sky pixels)
    gy: np.ndarray
    dist: np.ndarray  # (H, W) metres along the ray (_MAX_GROUND on sky pixels)
    sky_az: np.ndarray  # (H, W) azimuth in the ego frame
    sky_el: np.ndarray  # (H, W) elevation


def half_res_camera_matrix(mount: Mount) -> np.ndarray:
    """The intrinsics of the half-resolution raster (pixel centres: u_half = (u + 0.5) / 2 - 0.5)."""
    fx, fy, cx, cy = mount.intrinsic
    return np.array(
        [[fx / 2, 0.0, (cx + 0.5) / 2 - 0.5], [0.0, fy / 2, (cy + 0.5) / 2 - 0.5], [0.0, 0.0, 1.0]]
    )


@lru_cache(maxsize=64)
def _rays(mount: Mount) -> _Rays:
    k = half_res_camera_matrix(mount)
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    u = (np.arange(_HW, dtype=np.float64) - cx) / fx
    v = (np.arange(_HH, dtype=np.float64) - cy) / fy
    cam = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((1, 1))), axis=-1)  # (H, W, 3)
    ray = cam @ mount.rotation.T  # (H, W, 3) ego frame (the mount's pitch and roll included)
    origin = np.array(mount.translation)
    ground = ray[..., 2] < -1e-6
    t = np.where(ground, -origin[2] / np.where(ground, ray[..., 2], -1.0), 0.0)  # (H, W)
    hit = origin + t[..., None] * ray  # (H, W, 3)
    dist = np.where(ground, t * np.linalg.norm(ray, axis=-1), _MAX_GROUND)
    az = np.arctan2(ray[..., 1], ray[..., 0])
    el = np.arctan2(ray[..., 2], np.hypot(ray[..., 0], ray[..., 1]))
    f32 = np.float32
    gx, gy = np.where(ground, hit[..., 0], 0.0), np.where(ground, hit[..., 1], 0.0)
    rows = np.flatnonzero(ground.any(axis=1))
    first = int(rows[0]) if len(rows) else _HH
    return _Rays(
        ground, first, gx.astype(f32), gy.astype(f32), dist.astype(f32), az.astype(f32), el.astype(f32)
    )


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
        if len(plan.actors) >= 255:
            raise ValueError(f"scene {plan.name}: {len(plan.actors)} actors; the id buffer holds 254")
        bank = plan.rand.object_colours
        self.parts = [
            object_parts(a, np.random.default_rng([plan.seed, plan.index, 14, a.look]), bank)
            for a in self.everything
        ]
        self.noise = noise_bank if noise_bank is not None else make_noise_bank()

    def _background(self, mount: Mount, t: float) -> np.ndarray:
        """Float32 BGR (half resolution) sky and ground before objects, in the plane-aligned camera."""
        rays, plan = _rays(mount), self.plan
        sky, a, b, c = self._camera_cache(mount, rays)
        # Ground: the atlas at each ray's road coordinates (the ego frame is the road frame at s_ego, so
        # the lateral offset and the arc length from the ego are fixed per camera and scene).
        r0 = rays.first_ground_row  # rows above it are all sky
        mx, my_base = (m[r0:] for m in self._road_maps(mount, rays))
        rows = np.float32(self.atlas.shape[0])
        my = (my_base + np.float32((plan.ego_speed * t) % _ATLAS_PERIOD / _ATLAS_RES)) % rows
        near = cv2.remap(self.atlas, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        far = cv2.remap(self.atlas_far, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        ground = near.astype(np.float32)
        ground *= a[r0:]
        ground += far * b[r0:]
        ground += c[r0:]
        img = sky.copy()
        np.copyto(img[r0:], ground, where=rays.ground[r0:, :, None])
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
        key = "cam:" + mount.channel
        if key not in self.cache:
            look = self.look
            el = rays.sky_el
            w = np.clip(el / 0.5, 0.0, 1.0)[..., None] ** 0.7
            sky = look.sky_horizon * (1 - w) + look.sky_top * w
            cam = CAMERA_INDEX.get(mount.channel, 0)
            wd = self.clouds.shape[1]
            cloud = np.roll(self.clouds, -cam * wd // 6, axis=1)[:, :_HW]
            cloud = (
                np.clip(cloud, 0, 1)[..., None] * np.clip(el / 0.05, 0, 1)[..., None]
            )  # none at the horizon
            sky = sky * (1 - cloud) + np.float32(235.0) * cloud
            wf = np.clip((rays.dist - 12.0) / 35.0, 0.0, 1.0)[..., None]
            lit = look.ambient + (1 - look.ambient) * max(0.0, float(look.sun[2]))
            haze = 1.0 - np.exp(-np.minimum(rays.dist, _MAX_GROUND) / np.float32(look.haze))
            haze = np.where(rays.dist >= _MAX_GROUND, 1.0, haze)[..., None]
            a = ((1 - wf) * (1 - haze) * lit).astype(np.float32)
            b = (wf * (1 - haze) * lit).astype(np.float32)
            c = (haze * look.sky_horizon).astype(np.float32)
            self.cache[key] = (sky.astype(np.float32), a, b, c)
        return self.cache[key]

    def _body_warp(self, mount: Mount, t: float, img: np.ndarray) -> np.ndarray:
        """The plane-aligned camera's background seen by the camera pitched and rolled with the ego's body:
        the homography K R_m^T R_body^T R_m K^-1 of a pure rotation (the camera moves by millimetres)."""
        r_body = self.plan.body.matrix(t)
        if np.allclose(r_body, np.eye(3)):
            return img
        k, r_m = half_res_camera_matrix(mount), mount.rotation
        h = k @ r_m.T @ r_body.T @ r_m @ np.linalg.inv(k)
        return cv2.warpPerspective(
            img, h, (_HW, _HH), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )

    def _shadow_mask(self, corners_world: np.ndarray, rot, trans, k) -> np.ndarray:
        """uint8 mask (half resolution) of the boxes' shadows on the ground plane along the sun direction."""
        mask = np.zeros((_HH, _HW), np.uint8)
        ground = self.plan.ground
        pts = ground.drop(corners_world, self.look.sun)  # (N, 8, 3) on the plane
        for poly in pts:
            hull = cv2.convexHull(poly[:, :2].astype(np.float32)).reshape(-1, 2).astype(np.float64)
            on_plane = np.concatenate([hull, ground.height(hull)[:, None]], 1)  # (m, 3) global
            self._fill(mask, on_plane @ rot.T + trans, 255, k)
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
        """(BGR uint8 image at the camera's size, per actor (visible px, silhouette px) at half res or None)."""
        plan = self.plan
        k = half_res_camera_matrix(mount)
        rot, trans = world_to_sensor(plan, mount, t)
        allst = all_states(plan, t)
        n_act = len(plan.actors)
        corners_w = box_corners(allst)  # (M, 8, 3) global
        corners = corners_w @ rot.T + trans  # camera frame
        inside = corners @ _CLIP_N.T >= _CLIP_D  # (M, 8, planes)
        visible = ~np.any(np.all(~inside, axis=1), axis=1)
        cam_pos = -rot.T @ trans
        shadows = self._shadow_mask(corners_w[visible], rot, trans, k)
        img = self._body_warp(mount, t, self._background(mount, t))
        img *= (1.0 - (0.45 / 255.0) * shadows.astype(np.float32))[..., None]
        img = np.clip(img, 0, 255).astype(np.uint8)
        ids = np.zeros((_HH, _HW), np.uint8) if visibility else None
        hulls = [None] * n_act
        depth = np.linalg.norm(allst.centres @ rot.T + trans, axis=1)
        for i in np.argsort(-depth, kind="stable"):
            if not visible[i]:
                continue
            self._draw_box(img, i, allst, corners_w[i], corners[i], cam_pos, depth[i], k)
            if ids is not None:
                hull = _silhouette(corners[i], inside[i], k)
                if hull is not None:
                    cv2.fillConvexPoly(
                        ids, hull, int(i + 1) if i < n_act else 255, lineType=cv2.LINE_8, shift=4
                    )
                    if i < n_act:
                        hulls[i] = hull
        vis = visible_fractions(ids, hulls, n_act, (_HW, _HH)) if ids is not None else None
        return self._camera(mount, img, rng), vis

    def _draw_box(self, img, i: int, allst: ActorStates, cw, corners, cam_pos, depth: float, k) -> None:
        """Paints box i's faces that look at the camera, each part shaded by its normal against the sun."""
        look = self.look
        cos, sin = math.cos(allst.yaws[i]), math.sin(allst.yaws[i])
        faces = []
        for name, (quad, (nx, ny)) in _SIDE_FACES.items():
            n = np.array([nx * cos - ny * sin, nx * sin + ny * cos, 0.0])
            if n @ (cam_pos - cw[list(quad)].mean(0)) > 0:
                faces.append((name, quad, n))
        if cam_pos[2] > cw[0, 2]:
            faces.append(("top", _TOP, np.array([0.0, 0.0, 1.0])))
        parts = self.parts[i]
        tiny = k[0, 0] * max(allst.sizes[i]) / max(depth, 1e-3) < 10.0  # pixels: body colour only
        for name, quad, n in faces:
            shade = look.ambient + (1 - look.ambient) * max(0.0, float(n @ look.sun))
            bl, br, tr, tl = (corners[j] for j in quad)
            ea, eb = br - bl, tl - bl
            quads = parts["side" if name in ("left", "right") else name]
            for a0, a1, b0, b1, colour, lit in quads[:1] if tiny else quads:
                poly = np.stack([bl + a0 * ea + b0 * eb, bl + a1 * ea + b0 * eb, bl + a1 * ea + b1 * eb,
                                 bl + a0 * ea + b1 * eb])  # fmt: skip
                f = shade if lit else 0.6 + 0.4 * shade
                self._fill(img, poly, tuple(float(min(255.0, c * f)) for c in colour), k)

    def _camera(self, mount: Mount, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Exposure, gamma, white balance, vignetting, blur, upsampling and sensor noise."""
        look = self.look
        gain = (
            look.exposure * math.exp(rng.normal(0.0, 0.05)) * look.white_balance * rng.uniform(0.97, 1.03, 3)
        )
        img = exposure(img, gain, look.gamma)
        img = cv2.multiply(img, _vignette(), scale=1.0 / 255.0)
        sigma = look.blur_sigma * rng.uniform(0.7, 1.3)
        img = cv2.GaussianBlur(img, (0, 0), sigma)
        img = cv2.resize(img, (IMAGE_W, IMAGE_H), interpolation=cv2.INTER_LINEAR)
        return add_noise(img, look.noise_sigma, rng, self.noise)


@lru_cache(maxsize=1)
def _vignette() -> np.ndarray:
    yy, xx = np.mgrid[0:_HH, 0:_HW].astype(np.float32)
    r2 = ((xx - _HW / 2) / (_HW / 2)) ** 2 + ((yy - _HH / 2) / (_HW / 2)) ** 2
    vig = np.clip(255.0 * (1.0 - 0.22 * r2), 0, 255).astype(np.uint8)
    return cv2.merge([vig, vig, vig])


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
        for cam in plan.fmt.cameras:  # the scene's jittered rig
            r.render(cam, t, np.random.default_rng(n), visibility=True)
            n += 1
    print(f"setup {setup * 1e3:.0f} ms, {(time.perf_counter() - start) / n * 1e3:.1f} ms per image")
