"""A small synthetic recording in nuScenes format, for tests, demos and benchmarks without the real data.

`make_recording` writes DATAROOT/<version>/ with the 13 tables and a splits.json, camera JPEGs that show
each annotated object as a flat-coloured silhouette (its 3D box projected with the real calibration),
nuScenes binary radar .pcd sweeps with points on the objects (ego-motion-compensated Doppler), clutter and
points the devkit's default filters drop, and a tiny LIDAR_TOP keyframe file per sample. The official
nuscenes-devkit loads it. `faults=True` adds "scene-faults" with broken inputs listed in faults.json.

Everything is deterministic for a seed. Frames: global (x, y, z up), ego (x forward, y left, z up),
camera (x right, y down, z forward), radar/lidar as mounted. The console script is
`sparc-make-recording` (see `main`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sparc.runtime.sources.pcd import NUSCENES_RADAR_FIELDS, read_nuscenes_radar_pcd, write_nuscenes_radar_pcd

IMAGE_W, IMAGE_H = 1600, 900
KEYFRAME_HZ, CAMERA_HZ, RADAR_HZ = 2.0, 12.0, 13.0
JPEG_QUALITY = 80
RADAR_FOV_DEG, RADAR_RANGE = 60.0, 70.0
PRE_ROLL_S = 0.5  # radar sweeps recorded before the first keyframe (for multi-sweep accumulation)
SPLIT_MAIN, SPLIT_FAULTS, SPLIT_ALL = "synthetic_val", "synthetic_faults", "synthetic_all"
FAULT_SCENE = "scene-faults"
SKY_BGR, GROUND_BGR = (235, 206, 135), (90, 90, 90)
_T0_US = 1533151603512404  # first keyframe of the first scene (2018-08-01, like nuScenes)
# Camera frame axes in the sensor's "x forward, y left, z up" frame: columns are cam x, y, z.
_CAM_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Mount:
    """A sensor's mounting on the ego vehicle (nuScenes-like values) and, for cameras, intrinsics."""

    channel: str
    modality: str
    translation: tuple[float, float, float]
    yaw_deg: float
    intrinsic: tuple[float, float, float, float] | None = None  # fx, fy, cx, cy

    @property
    def rotation(self) -> np.ndarray:
        """sensor -> ego rotation (3, 3)."""
        r = _rot_z(math.radians(self.yaw_deg))
        return r @ _CAM_AXES if self.modality == "camera" else r

    @property
    def camera_matrix(self) -> np.ndarray:
        fx, fy, cx, cy = self.intrinsic
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


CAMERAS = (
    Mount("CAM_FRONT", "camera", (1.70, 0.016, 1.51), 0.0, (1266.417, 1266.417, 816.267, 491.507)),
    Mount("CAM_FRONT_RIGHT", "camera", (1.55, -0.49, 1.50), -55.0, (1260.847, 1260.847, 807.968, 495.335)),
    Mount("CAM_BACK_RIGHT", "camera", (1.03, -0.48, 1.57), -110.0, (1259.514, 1259.514, 807.252, 501.196)),
    Mount("CAM_BACK", "camera", (0.03, 0.0, 1.58), 180.0, (809.221, 809.221, 829.219, 481.772)),
    Mount("CAM_BACK_LEFT", "camera", (1.04, 0.48, 1.56), 110.0, (1256.748, 1256.748, 792.113, 492.776)),
    Mount("CAM_FRONT_LEFT", "camera", (1.52, 0.49, 1.51), 55.0, (1272.598, 1272.598, 826.616, 479.752)),
)
RADARS = (
    Mount("RADAR_FRONT", "radar", (3.41, 0.0, 0.50), 0.0),
    Mount("RADAR_FRONT_LEFT", "radar", (2.42, 0.80, 0.50), 90.0),
    Mount("RADAR_FRONT_RIGHT", "radar", (2.42, -0.80, 0.50), -90.0),
    Mount("RADAR_BACK_LEFT", "radar", (-0.56, 0.61, 0.50), 176.0),
    Mount("RADAR_BACK_RIGHT", "radar", (-0.56, -0.61, 0.50), -174.0),
)
LIDAR = Mount("LIDAR_TOP", "lidar", (0.94, 0.0, 1.84), -90.0)
# Camera keyframe offsets from the sample time (ms): the cameras fire as the lidar sweeps past them.
_CAMERA_OFFSET_MS = (12.0, 20.0, 37.0, 45.0, -22.0, -6.0)


@dataclass(frozen=True)
class ObjectClass:
    """One of the 10 nuScenes detection classes as the generator draws it."""

    detection_name: str
    category: str
    size: tuple[float, float, float]  # w, l, h (m)
    colour: tuple[int, int, int]  # BGR fill of its silhouette in the JPEGs
    rcs: float  # mean radar cross-section (dBsm)
    radar_points: int  # returns per visible sweep


OBJECT_CLASSES = {c.detection_name: c for c in (
    ObjectClass("car", "vehicle.car", (1.9, 4.6, 1.7), (40, 40, 220), 8.0, 3),
    ObjectClass("truck", "vehicle.truck", (2.5, 7.0, 3.0), (0, 160, 255), 15.0, 5),
    ObjectClass("construction_vehicle", "vehicle.construction", (2.8, 6.5, 3.2), (0, 230, 230), 14.0, 4),
    ObjectClass("bus", "vehicle.bus.rigid", (2.9, 11.0, 3.4), (220, 60, 0), 18.0, 6),
    ObjectClass("trailer", "vehicle.trailer", (2.6, 10.0, 3.6), (200, 0, 200), 16.0, 4),
    ObjectClass("barrier", "movable_object.barrier", (2.3, 0.5, 1.0), (255, 255, 255), 2.0, 1),
    ObjectClass("motorcycle", "vehicle.motorcycle", (0.8, 2.1, 1.5), (120, 0, 90), 3.0, 2),
    ObjectClass("bicycle", "vehicle.bicycle", (0.6, 1.7, 1.3), (230, 230, 0), 0.0, 1),
    ObjectClass("pedestrian", "human.pedestrian.adult", (0.7, 0.7, 1.75), (0, 220, 0), -3.0, 1),
    ObjectClass("traffic_cone", "movable_object.trafficcone", (0.4, 0.4, 0.9), (150, 120, 255), -6.0, 1),
)}
ATTRIBUTES = ("vehicle.moving", "vehicle.parked", "vehicle.stopped", "pedestrian.moving", "pedestrian.standing",
              "pedestrian.sitting_lying_down", "cycle.with_rider", "cycle.without_rider")
VISIBILITIES = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))
FAULT_KINDS = ("missing_jpeg", "truncated_jpeg", "wrong_size_jpeg", "truncated_pcd", "nan_pcd", "empty_pcd",
               "oversized_pcd")
_FAULT_CHANNELS = ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_BACK", "RADAR_FRONT", "RADAR_FRONT_LEFT",
                   "RADAR_FRONT_RIGHT", "RADAR_BACK_LEFT")

# Where objects are placed, relative to the ego at mid-scene along its (curved) road:
# (class, metres ahead, metres left, motion, speed along the road in m/s; None = the ego's speed).
_SLOTS = (
    ("car", 14.0, 0.0, "moving", None), ("car", -13.0, 0.0, "moving", None),
    ("car", 32.0, 3.0, "moving", -6.0), ("car", 7.0, 6.0, "parked", 0.0), ("car", -9.0, -6.0, "parked", 0.0),
    ("truck", 28.0, -6.5, "parked", 0.0), ("bus", -34.0, 3.2, "moving", -5.0),
    ("trailer", -28.0, 6.8, "parked", 0.0), ("construction_vehicle", 44.0, 7.5, "parked", 0.0),
    ("pedestrian", 10.0, 8.5, "moving", 1.3), ("pedestrian", -6.0, -8.5, "standing", 0.0),
    ("pedestrian", 20.0, -8.7, "moving", -1.2), ("bicycle", 4.0, -2.6, "moving", 3.5),
    ("motorcycle", 22.0, -2.4, "moving", 5.0), ("barrier", 12.0, -4.2, "across", 0.0),
    ("barrier", 15.0, -4.2, "across", 0.0), ("traffic_cone", 8.0, 4.6, "static", 0.0),
    ("traffic_cone", 10.0, 4.6, "static", 0.0),
)


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat_from_matrix(r: np.ndarray) -> list[float]:
    """[w, x, y, z] (w >= 0) of a rotation matrix, by Shepperd's method (stable for any angle)."""
    tr = float(np.trace(r))
    cands = [tr, r[0, 0], r[1, 1], r[2, 2]]
    i = int(np.argmax(cands))
    if i == 0:
        q = [1.0 + tr, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]
    elif i == 1:
        q = [r[2, 1] - r[1, 2], 1.0 + 2 * r[0, 0] - tr, r[0, 1] + r[1, 0], r[0, 2] + r[2, 0]]
    elif i == 2:
        q = [r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1.0 + 2 * r[1, 1] - tr, r[1, 2] + r[2, 1]]
    else:
        q = [r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1.0 + 2 * r[2, 2] - tr]
    q = np.array(q) / np.linalg.norm(q)
    return [float(v) for v in (q if q[0] >= 0 else -q)]


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)]


# ---------------------------------------------------------------- the world: a curved road, ego, actors

@dataclass(frozen=True)
class Road:
    """A circular arc (constant curvature) the ego drives along; s = arc length (m) from the start."""

    origin: tuple[float, float]
    heading: float
    curvature: float

    def heading_at(self, s):
        return self.heading + self.curvature * np.asarray(s, dtype=np.float64)

    def point(self, s, lateral=0.0) -> np.ndarray:
        """Global (..., 2) of the points `lateral` metres left of the road at arc lengths s."""
        s = np.asarray(s, dtype=np.float64)
        k, h0, h = self.curvature, self.heading, self.heading_at(s)
        if abs(k) < 1e-9:
            base = np.stack([math.cos(h0) * s, math.sin(h0) * s], axis=-1)
        else:
            base = np.stack([np.sin(h) - math.sin(h0), math.cos(h0) - np.cos(h)], axis=-1) / k
        normal = np.stack([-np.sin(h), np.cos(h)], axis=-1)
        return np.asarray(self.origin) + base + np.asarray(lateral, dtype=np.float64)[..., None] * normal


@dataclass(frozen=True)
class Actor:
    """An annotated object moving along the road at a constant speed (0 = static)."""

    cls: ObjectClass
    s0: float  # arc length at t = 0
    lateral: float
    speed: float  # along the road, m/s (negative = towards the road's start)
    yaw_offset: float  # box yaw relative to the road heading
    motion: str


@dataclass(frozen=True)
class ActorStates:
    """All actors at one time: global centres (N, 3), yaws (N,), velocities (N, 3), sizes w l h (N, 3)."""

    centres: np.ndarray
    yaws: np.ndarray
    velocities: np.ndarray
    sizes: np.ndarray


@dataclass(frozen=True)
class ScenePlan:
    """Everything that defines one scene: the road, the ego's speed, the actors and the keyframe times."""

    index: int
    name: str
    log_name: str
    t0_us: int
    frames: int
    road: Road
    ego_speed: float
    actors: tuple[Actor, ...]

    def ego_pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """ego -> global rotation (3, 3) and translation (3,) at t seconds after the first keyframe."""
        s = self.ego_speed * t
        xy = self.road.point(s)
        return _rot_z(float(self.road.heading_at(s))), np.array([xy[0], xy[1], 0.0])

    def ego_velocity(self, t: float) -> np.ndarray:
        h = float(self.road.heading_at(self.ego_speed * t))
        return self.ego_speed * np.array([math.cos(h), math.sin(h), 0.0])

    def seconds(self, timestamp_us: int) -> float:
        return (timestamp_us - self.t0_us) * 1e-6

    def states(self, t: float) -> ActorStates:
        """Every actor's box and velocity at time t (the velocity is the exact time derivative)."""
        a = self.actors
        speed = np.array([x.speed for x in a])
        lateral = np.array([x.lateral for x in a])
        s = np.array([x.s0 for x in a]) + speed * t
        heading = self.road.heading_at(s)
        sizes = np.array([x.cls.size for x in a])
        xy = self.road.point(s, lateral)  # (N, 2)
        centres = np.concatenate([xy, sizes[:, 2:3] / 2.0], axis=1)  # (N, 3): boxes stand on z = 0
        v = speed * (1.0 - self.road.curvature * lateral)
        vel = np.stack([v * np.cos(heading), v * np.sin(heading), np.zeros_like(v)], axis=1)  # (N, 3)
        return ActorStates(centres, heading + np.array([x.yaw_offset for x in a]), vel, sizes)


def _plan_scene(seed: int, index: int, name: str, frames: int) -> ScenePlan:
    rng = np.random.default_rng([seed, index, 1])
    origin = (600.0 + (index * 547.31 + seed * 13.7) % 1200.0, 800.0 + (index * 311.93 + seed * 7.1) % 1000.0)
    speed = float(rng.uniform(4.0, 8.0))
    road = Road(origin, float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(-0.006, 0.006)))
    t_mid = (frames - 1) / KEYFRAME_HZ / 2.0
    actors = []
    for cls_name, ahead, left, motion, slot_speed in _SLOTS:
        v = speed if slot_speed is None else slot_speed
        s_mid = speed * t_mid + ahead + float(rng.uniform(-1.0, 1.0))
        if motion == "across":
            yaw_offset = math.pi / 2.0
        elif v != 0.0:
            yaw_offset = math.pi if v < 0 else 0.0  # facing the way it moves
        else:
            yaw_offset = math.pi if rng.random() < 0.3 else 0.0  # parked either way round
        actors.append(Actor(OBJECT_CLASSES[cls_name], s_mid - v * t_mid, left + float(rng.uniform(-0.2, 0.2)),
                            v, yaw_offset, motion))
    t0 = _T0_US + index * 3_600_000_000 + seed * 86_400_000_000
    return ScenePlan(index, name, f"synthetic-{seed}-{name}", t0, frames, road, speed, tuple(actors))


# ---------------------------------------------------------------- sensor timelines

@dataclass(frozen=True)
class Capture:
    """One sample_data record to be: channel, timestamp, keyframe flag, the sample it belongs to."""

    channel: str
    timestamp: int
    is_key_frame: bool
    sample_index: int  # the keyframe's sample, or for a sweep the next keyframe's sample


def _camera_captures(plan: ScenePlan, cam_index: int) -> list[Capture]:
    """12 Hz: every keyframe followed by 5 sweeps; 6 periods = one keyframe interval (0.5 s)."""
    per_key = int(round(CAMERA_HZ / KEYFRAME_HZ))
    offset = _CAMERA_OFFSET_MS[cam_index] * 1000.0
    caps = []
    for k in range(plan.frames):
        for j in range(per_key if k < plan.frames - 1 else 1):
            t_us = plan.t0_us + round(k * 1e6 / KEYFRAME_HZ + j * 1e6 / CAMERA_HZ + offset)
            caps.append(Capture(CAMERAS[cam_index].channel, t_us, j == 0, k if j == 0 else k + 1))
    return caps


def _radar_captures(plan: ScenePlan, radar_index: int) -> list[Capture]:
    """13 Hz free-running with a per-radar phase; the keyframe is the sweep nearest each sample time."""
    period = 1e6 / RADAR_HZ
    start = -PRE_ROLL_S * 1e6 + (radar_index * 0.173 + 0.05) * period
    n = int(((plan.frames - 1) / KEYFRAME_HZ * 1e6 - start) / period) + 2
    times = start + np.arange(n) * period
    keys = {int(np.argmin(np.abs(times - k * 1e6 / KEYFRAME_HZ))): k for k in range(plan.frames)}
    caps = []
    for i in range(max(keys) + 1):
        sample = keys.get(i, next((k for j, k in sorted(keys.items()) if j > i), 0))
        caps.append(Capture(RADARS[radar_index].channel, plan.t0_us + round(times[i]), i in keys, sample))
    return caps


def _lidar_captures(plan: ScenePlan) -> list[Capture]:
    return [Capture(LIDAR.channel, plan.t0_us + round(k * 1e6 / KEYFRAME_HZ), True, k) for k in range(plan.frames)]


# ---------------------------------------------------------------- rendering

# Unit box corners (8, 3), index = 4 * ix + 2 * iy + iz; box x along the length, y along the width.
_UNIT_CORNERS = np.array([[sx, sy, sz] for sx in (0.5, -0.5) for sy in (0.5, -0.5) for sz in (0.5, -0.5)])
_FACES = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))
# Clip half-spaces in camera coordinates (n . p >= d): the near plane and a frustum (|x|, |y| <= 4 z) much
# wider than any image, which keeps pixel coordinates small enough for OpenCV.
_CLIP_N = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 4.0], [-1.0, 0.0, 4.0], [0.0, 1.0, 4.0], [0.0, -1.0, 4.0]])
_CLIP_D = np.array([0.5, 0.0, 0.0, 0.0, 0.0])


def box_corners(states: ActorStates) -> np.ndarray:
    """(N, 8, 3) global corners of every actor's box."""
    local = _UNIT_CORNERS[None] * states.sizes[:, None, [1, 0, 2]]  # (N, 8, 3): l, w, h
    c, s = np.cos(states.yaws)[:, None], np.sin(states.yaws)[:, None]  # (N, 1)
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return np.stack([x, y, local[..., 2]], axis=-1) + states.centres[:, None, :]  # (N, 8, 3)


def _clip_polygon(poly: list[tuple[float, float, float]], planes: list[int]) -> list[tuple[float, float, float]]:
    """Sutherland-Hodgman clipping of a convex 3D polygon against the clip half-spaces `planes`."""
    for j in planes:
        (nx, ny, nz), d = _CLIP_N[j].tolist(), float(_CLIP_D[j])
        out = []
        for i, p in enumerate(poly):
            q = poly[i - 1]
            dp = nx * p[0] + ny * p[1] + nz * p[2] - d
            dq = nx * q[0] + ny * q[1] + nz * q[2] - d
            if (dp >= 0) != (dq >= 0):
                f = dq / (dq - dp)
                out.append((q[0] + (p[0] - q[0]) * f, q[1] + (p[1] - q[1]) * f, q[2] + (p[2] - q[2]) * f))
            if dp >= 0:
                out.append(p)
        poly = out
        if not poly:
            break
    return poly


def world_to_sensor(plan: ScenePlan, mount: Mount, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) mapping global points p to the sensor's coordinates R @ p + t at time t."""
    r_e, t_e = plan.ego_pose(t)
    r_s = r_e @ mount.rotation
    t_s = r_e @ np.array(mount.translation) + t_e
    return r_s.T, -r_s.T @ t_s


def _silhouette(corners: np.ndarray, inside: np.ndarray, k: np.ndarray) -> np.ndarray | None:
    """Pixel polygon (4 fractional bits) of a box seen from the camera: the hull of its (clipped) corners."""
    if inside.all():
        verts = corners
    else:
        planes = np.flatnonzero(~inside.all(axis=0)).tolist()  # only the planes some corner violates
        pts = [tuple(c) for c in corners.tolist()]
        clipped = [_clip_polygon([pts[i] for i in face], planes) for face in _FACES]
        verts = np.array([p for poly in clipped for p in poly]).reshape(-1, 3)
        if len(verts) < 3:
            return None
    pts = verts @ k.T  # (m, 3) homogeneous pixels
    px = np.round(pts[:, :2] / pts[:, 2:3] * 16.0).astype(np.int32)  # (m, 2)
    return cv2.convexHull(px)


def render_camera(plan: ScenePlan, mount: Mount, t: float, background: np.ndarray) -> np.ndarray:
    """The BGR image of camera `mount` at time t: sky, ground and each actor's flat-coloured silhouette."""
    img = background.copy()
    rot, trans = world_to_sensor(plan, mount, t)
    states = plan.states(t)
    corners = box_corners(states) @ rot.T + trans  # (N, 8, 3) camera frame
    inside = corners @ _CLIP_N.T >= _CLIP_D  # (N, 8, planes)
    visible = ~np.any(np.all(~inside, axis=1), axis=1)  # no clip plane has all 8 corners outside
    depth = np.linalg.norm(states.centres @ rot.T + trans, axis=1)
    k = mount.camera_matrix
    for i in np.argsort(-depth, kind="stable"):  # far to near: near objects occlude
        if visible[i]:
            hull = _silhouette(corners[i], inside[i], k)
            if hull is not None:
                cv2.fillConvexPoly(img, hull, plan.actors[i].cls.colour, lineType=cv2.LINE_8, shift=4)
    return img


def _background(mount: Mount) -> np.ndarray:
    """Sky above the horizon (the row of the principal point: the cameras have no pitch), ground below."""
    img = np.empty((IMAGE_H, IMAGE_W, 3), np.uint8)
    horizon = int(round(mount.intrinsic[3]))
    img[:horizon] = SKY_BGR
    img[horizon:] = GROUND_BGR
    return img


def _encode_jpeg(path: Path, img: np.ndarray) -> None:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY, cv2.IMWRITE_JPEG_OPTIMIZE, 1])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode {path}")
    path.write_bytes(buf.tobytes())


# ---------------------------------------------------------------- radar

_F = {name: i for i, name in enumerate(NUSCENES_RADAR_FIELDS)}


def _radar_rows(rng: np.random.Generator, xy: np.ndarray, rcs: np.ndarray, v_comp: np.ndarray,
                v_raw: np.ndarray, dyn_prop: np.ndarray) -> np.ndarray:
    """[n, 18] radar points with valid states (they pass the devkit's default filters)."""
    n = len(xy)
    pts = np.zeros((n, 18), np.float32)
    pts[:, _F["x"]], pts[:, _F["y"]] = xy[:, 0], xy[:, 1]
    pts[:, _F["z"]] = rng.normal(0.0, 0.05, n)
    pts[:, _F["dyn_prop"]] = dyn_prop
    pts[:, _F["id"]] = np.arange(n)
    pts[:, _F["rcs"]] = rcs
    pts[:, _F["vx"]], pts[:, _F["vy"]] = v_raw[:, 0], v_raw[:, 1]
    pts[:, _F["vx_comp"]], pts[:, _F["vy_comp"]] = v_comp[:, 0], v_comp[:, 1]
    pts[:, _F["is_quality_valid"]] = 1
    pts[:, _F["ambig_state"]] = 3
    for name in ("x_rms", "y_rms", "vx_rms", "vy_rms"):
        pts[:, _F[name]] = rng.integers(3, 18, n)
    pts[:, _F["invalid_state"]] = 0
    pts[:, _F["pdh0"]] = 1
    return pts


def _in_fov(p: np.ndarray) -> np.ndarray:
    """Bool (n,) of sensor-frame points (n, 3) inside the radar's range and azimuth field of view."""
    r = np.hypot(p[:, 0], p[:, 1])
    return (r > 1.0) & (r < RADAR_RANGE) & (np.abs(np.degrees(np.arctan2(p[:, 1], p[:, 0]))) < RADAR_FOV_DEG)


def make_radar_sweep(plan: ScenePlan, mount: Mount, t: float, rng: np.random.Generator,
                     extra_clutter: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """[n, 18] points of radar `mount` at t, and per point the actor index (-1 = clutter / filtered).

    Object points lie in the object's footprint (z near the radar's height); vx_comp, vy_comp are the
    object's global velocity rotated into the radar frame (ego-motion compensated), vx, vy the velocity
    relative to the moving radar. `extra_clutter` adds clutter points (the oversized-sweep fault).
    """
    rot, trans = world_to_sensor(plan, mount, t)
    r_e, _ = plan.ego_pose(t)
    lever = r_e @ np.array(mount.translation)
    yaw_rate = plan.road.curvature * plan.ego_speed
    v_sensor = plan.ego_velocity(t) + yaw_rate * np.array([-lever[1], lever[0], 0.0])  # global (3,)
    st = plan.states(t)
    seen = np.flatnonzero(_in_fov(st.centres @ rot.T + trans))
    owner = np.repeat(seen, [plan.actors[i].cls.radar_points for i in seen])  # (m,)
    local = rng.uniform(-0.4, 0.4, (len(owner), 2)) * st.sizes[owner][:, [1, 0]]  # (m, 2): along l, w
    c, s = np.cos(st.yaws[owner]), np.sin(st.yaws[owner])
    offset = np.stack([local[:, 0] * c - local[:, 1] * s, local[:, 0] * s + local[:, 1] * c,
                       np.zeros(len(owner))], axis=1)  # (m, 3) global
    p = (st.centres[owner] + offset) @ rot.T + trans  # (m, 3) radar frame
    v_comp = st.velocities[owner] @ rot.T  # (m, 3)
    v_raw = (st.velocities[owner] - v_sensor) @ rot.T
    radial = np.sum(v_comp[:, :2] * p[:, :2], axis=1) / np.maximum(np.hypot(p[:, 0], p[:, 1]), 1e-6)
    speed = np.linalg.norm(st.velocities[owner], axis=1)
    dyn = np.where(speed < 0.3, 1, np.where(radial < -0.3, 2, 0))
    rcs = np.array([plan.actors[i].cls.rcs for i in owner]).reshape(-1) + rng.normal(0.0, 2.0, len(owner))
    on_objects = _radar_rows(rng, p[:, :2], rcs, v_comp[:, :2] + rng.normal(0.0, 0.05, (len(owner), 2)),
                             v_raw[:, :2] + rng.normal(0.0, 0.05, (len(owner), 2)), dyn)
    v_static = rot @ -v_sensor  # the static world seen from the moving radar
    clutter = _clutter(rng, int(rng.integers(10, 16)) + extra_clutter, v_static)
    dropped = _filtered(rng, int(rng.integers(6, 11)), v_static)
    clutter = clutter[_outside_boxes(clutter, st, rot, trans)]  # the static world is not inside objects
    dropped = dropped[_outside_boxes(dropped, st, rot, trans)]
    points = np.concatenate([on_objects, clutter, dropped])  # (n, 18)
    points[:, _F["id"]] = np.arange(len(points))
    return points, np.concatenate([owner, np.full(len(clutter) + len(dropped), -1)])


def _outside_boxes(points: np.ndarray, st: ActorStates, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """Bool (n,) of radar points (n, 18) whose xy lies outside every actor's footprint grown by 0.5 m."""
    xyz = np.concatenate([points[:, :2], np.zeros((len(points), 1))], axis=1).astype(np.float64)
    xy = ((xyz - trans) @ rot)[:, None, :2] - st.centres[None, :, :2]  # (n, N, 2) global offsets
    c, s = np.cos(st.yaws), np.sin(st.yaws)
    along = xy[..., 0] * c + xy[..., 1] * s  # (n, N) box frame
    across = -xy[..., 0] * s + xy[..., 1] * c
    inside = (np.abs(along) < st.sizes[:, 1] / 2 + 0.5) & (np.abs(across) < st.sizes[:, 0] / 2 + 0.5)
    return ~inside.any(axis=1)


def _clutter(rng, n: int, v_static: np.ndarray) -> np.ndarray:
    """Returns of the static world (guard rails, poles): zero compensated velocity up to noise."""
    r = rng.uniform(3.0, RADAR_RANGE, n)
    az = np.radians(rng.uniform(-RADAR_FOV_DEG, RADAR_FOV_DEG, n))
    xy = np.stack([r * np.cos(az), r * np.sin(az)], axis=1)  # (n, 2)
    v_raw = np.tile(v_static[:2], (n, 1)) + rng.normal(0.0, 0.05, (n, 2))
    return _radar_rows(rng, xy, rng.uniform(-10.0, 10.0, n), rng.normal(0.0, 0.1, (n, 2)), v_raw,
                       rng.choice([1, 3, 5], n))


def _filtered(rng, n: int, v_static: np.ndarray) -> np.ndarray:
    """Clutter with one state the devkit's default filters reject (invalid, stopped or ambiguous)."""
    pts = _clutter(rng, n, v_static)
    which = rng.integers(0, 3, n)
    pts[which == 0, _F["invalid_state"]] = rng.choice([1, 2, 3, 6, 7, 14], int((which == 0).sum()))
    pts[which == 1, _F["dyn_prop"]] = 7
    pts[which == 2, _F["ambig_state"]] = rng.choice([0, 1, 2, 4], int((which == 2).sum()))
    return pts


# ---------------------------------------------------------------- tables and files

TABLES = ("attribute", "calibrated_sensor", "category", "ego_pose", "instance", "log", "map", "sample",
          "sample_annotation", "sample_data", "scene", "sensor", "visibility")


def _attribute(actor: Actor) -> str | None:
    """The nuScenes attribute rule: moving above 0.2 m/s, else parked / stopped / standing / no rider."""
    name, moving = actor.cls.detection_name, abs(actor.speed) > 0.2
    if name in ("barrier", "traffic_cone"):
        return None
    if name == "pedestrian":
        return "pedestrian.moving" if moving else "pedestrian.standing"
    if name in ("bicycle", "motorcycle"):
        return "cycle.with_rider" if moving else "cycle.without_rider"
    if moving:
        return "vehicle.moving"
    return "vehicle.stopped" if name == "bus" else "vehicle.parked"


def _visibility(distance: float) -> str:
    return "4" if distance < 20 else "3" if distance < 35 else "2" if distance < 50 else "1"


class _RecordingWriter:
    """Builds the 13 tables scene by scene and writes the data files (JPEG encoding on a thread pool)."""

    def __init__(self, root: Path, seed: int, pool: ThreadPoolExecutor) -> None:
        self.root, self.seed, self.pool = root, seed, pool
        self.tables: dict[str, list[dict]] = {name: [] for name in TABLES}
        self.pending: list = []
        # (scene, channel, sample index) -> (keyframe sample_data record, its index in the channel's chain)
        self.key_records: dict[tuple[str, str, int], tuple[dict, int]] = {}
        self._static_tables()

    def tok(self, *parts: object) -> str:
        """A deterministic 32-hex token (like nuScenes') for the seed and a record's identity."""
        return hashlib.md5("/".join(str(p) for p in (self.seed, *parts)).encode()).hexdigest()

    def _static_tables(self) -> None:
        t = self.tables
        for c in OBJECT_CLASSES.values():
            t["category"].append({"token": self.tok("category", c.category), "name": c.category,
                                  "description": f"synthetic {c.detection_name}"})
        for name in ATTRIBUTES:
            t["attribute"].append({"token": self.tok("attribute", name), "name": name, "description": name})
        for token, level in VISIBILITIES:
            t["visibility"].append({"token": token, "level": level, "description": f"visibility {level}"})
        for m in (*CAMERAS, *RADARS, LIDAR):
            t["sensor"].append({"token": self.tok("sensor", m.channel), "channel": m.channel,
                                "modality": m.modality})

    def add_scene(self, plan: ScenePlan) -> None:
        log_token = self.tok("log", plan.name)
        self.tables["log"].append({"token": log_token, "logfile": plan.log_name, "vehicle": "synthetic",
                                   "date_captured": "2018-08-01", "location": "synthetic"})
        sample_tokens = [self.tok("sample", plan.name, k) for k in range(plan.frames)]
        for k, token in enumerate(sample_tokens):
            self.tables["sample"].append({
                "token": token, "timestamp": plan.t0_us + round(k * 1e6 / KEYFRAME_HZ),
                "prev": sample_tokens[k - 1] if k > 0 else "", "next": sample_tokens[k + 1] if k + 1 < plan.frames
                else "", "scene_token": self.tok("scene", plan.name)})
        radar_counts = np.zeros((plan.frames, len(plan.actors)), np.int64)
        for i, mount in enumerate(CAMERAS):
            self._add_chain(plan, mount, _camera_captures(plan, i), sample_tokens, radar_counts)
        for i, mount in enumerate(RADARS):
            self._add_chain(plan, mount, _radar_captures(plan, i), sample_tokens, radar_counts)
        self._add_chain(plan, LIDAR, _lidar_captures(plan), sample_tokens, radar_counts)
        self._add_annotations(plan, sample_tokens, radar_counts)
        self.tables["scene"].append({
            "token": self.tok("scene", plan.name), "log_token": log_token, "nbr_samples": plan.frames,
            "first_sample_token": sample_tokens[0], "last_sample_token": sample_tokens[-1], "name": plan.name,
            "description": f"synthetic drive, {len(plan.actors)} objects, seed {self.seed}"})

    def _add_chain(self, plan: ScenePlan, mount: Mount, caps: list[Capture], sample_tokens: list[str],
                   radar_counts: np.ndarray) -> None:
        cs_token = self.tok("calibrated_sensor", plan.name, mount.channel)
        self.tables["calibrated_sensor"].append({
            "token": cs_token, "sensor_token": self.tok("sensor", mount.channel),
            "translation": list(mount.translation), "rotation": _quat_from_matrix(mount.rotation),
            "camera_intrinsic": mount.camera_matrix.tolist() if mount.intrinsic else []})
        tokens = [self.tok("sample_data", plan.name, mount.channel, i) for i in range(len(caps))]
        background = _background(mount) if mount.modality == "camera" else None
        for i, cap in enumerate(caps):
            t = plan.seconds(cap.timestamp)
            rot, trans = plan.ego_pose(t)
            self.tables["ego_pose"].append({"token": tokens[i], "timestamp": cap.timestamp,
                                            "rotation": _quat_from_matrix(rot), "translation": trans.tolist()})
            ext = {"camera": "jpg", "radar": "pcd", "lidar": "pcd.bin"}[mount.modality]
            folder = "samples" if cap.is_key_frame else "sweeps"
            filename = f"{folder}/{mount.channel}/{plan.log_name}__{mount.channel}__{cap.timestamp}.{ext}"
            record = {
                "token": tokens[i], "sample_token": sample_tokens[cap.sample_index], "ego_pose_token": tokens[i],
                "calibrated_sensor_token": cs_token, "timestamp": cap.timestamp, "fileformat": ext.split(".")[0],
                "is_key_frame": cap.is_key_frame, "height": IMAGE_H if background is not None else 0,
                "width": IMAGE_W if background is not None else 0, "filename": filename,
                "prev": tokens[i - 1] if i > 0 else "", "next": tokens[i + 1] if i + 1 < len(caps) else ""}
            self.tables["sample_data"].append(record)
            if cap.is_key_frame:
                self.key_records[(plan.name, mount.channel, cap.sample_index)] = (record, i)
            self._write_data(plan, mount, i, t, self.root / filename, background, cap, radar_counts)

    def _write_data(self, plan, mount, index, t, path: Path, background, cap, radar_counts) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        if mount.modality == "camera":
            img = render_camera(plan, mount, t, background)
            while len(self.pending) >= 6:  # bound the images waiting for the encoder
                self.pending.pop(0).result()
            self.pending.append(self.pool.submit(_encode_jpeg, path, img))
        elif mount.modality == "radar":
            rng = self.radar_rng(plan, mount, index)
            points, owners = make_radar_sweep(plan, mount, t, rng)
            write_nuscenes_radar_pcd(path, points)
            if cap.is_key_frame:
                np.add.at(radar_counts[cap.sample_index], owners[owners >= 0], 1)
        else:
            rot, trans = world_to_sensor(plan, mount, t)
            centres = plan.states(t).centres @ rot.T + trans  # (n, 3) lidar frame
            pts = np.concatenate([centres, np.full((len(centres), 1), 50.0), np.zeros((len(centres), 1))], 1)
            path.write_bytes(pts.astype(np.float32).tobytes())  # (n, 5): x y z intensity ring

    def radar_rng(self, plan: ScenePlan, mount: Mount, index: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, plan.index, 2, RADARS.index(mount), index])

    def _add_annotations(self, plan: ScenePlan, sample_tokens: list[str], radar_counts: np.ndarray) -> None:
        states = [plan.states(k / KEYFRAME_HZ) for k in range(plan.frames)]
        for a_idx, actor in enumerate(plan.actors):
            inst = self.tok("instance", plan.name, a_idx)
            anns = [self.tok("sample_annotation", plan.name, a_idx, k) for k in range(plan.frames)]
            attr = _attribute(actor)
            for k in range(plan.frames):
                centre, yaw = states[k].centres[a_idx], float(states[k].yaws[a_idx])
                dist = float(np.linalg.norm(centre[:2] - plan.ego_pose(k / KEYFRAME_HZ)[1][:2]))
                w, _, h = actor.cls.size
                self.tables["sample_annotation"].append({
                    "token": anns[k], "sample_token": sample_tokens[k], "instance_token": inst,
                    "visibility_token": _visibility(dist),
                    "attribute_tokens": [self.tok("attribute", attr)] if attr else [],
                    "translation": centre.tolist(), "size": list(actor.cls.size), "rotation": _yaw_quat(yaw),
                    "prev": anns[k - 1] if k > 0 else "", "next": anns[k + 1] if k + 1 < plan.frames else "",
                    "num_lidar_pts": max(1, int(4000.0 * w * h / max(dist, 1.0) ** 2)),
                    "num_radar_pts": int(radar_counts[k, a_idx])})
            self.tables["instance"].append({
                "token": inst, "category_token": self.tok("category", actor.cls.category),
                "nbr_annotations": plan.frames, "first_annotation_token": anns[0], "last_annotation_token": anns[-1]})

    def flush(self) -> None:
        for fut in self.pending:
            fut.result()
        self.pending.clear()

    def write_tables(self, version: str) -> None:
        map_token = self.tok("map")
        map_file = self.root / "maps" / f"{map_token}.png"
        map_file.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(map_file), np.full((16, 16), 128, np.uint8))
        self.tables["map"] = [{"token": map_token, "log_tokens": [r["token"] for r in self.tables["log"]],
                               "category": "semantic_prior", "filename": f"maps/{map_token}.png"}]
        out = self.root / version
        out.mkdir(parents=True, exist_ok=True)
        for name in TABLES:
            (out / f"{name}.json").write_text(json.dumps(self.tables[name], indent=0))


# ---------------------------------------------------------------- faults

def _apply_faults(writer: _RecordingWriter, plan: ScenePlan) -> list[dict]:
    """Breaks one keyframe input per fault kind in the faults scene; returns the manifest entries."""
    entries = []
    for i, (kind, channel) in enumerate(zip(FAULT_KINDS, _FAULT_CHANNELS)):
        k = 1 + i % (plan.frames - 1) if plan.frames > 1 else 0
        record, index = writer.key_records[(plan.name, channel, k)]
        detail = _break_file(writer, plan, kind, channel, record, index)
        entries.append({"scene": plan.name, "sample_token": record["sample_token"],
                        "sample_data_token": record["token"], "channel": channel,
                        "file": record["filename"], "kind": kind, "detail": detail})
    return entries


def _break_file(writer: _RecordingWriter, plan: ScenePlan, kind: str, channel: str, record: dict,
                index: int) -> str:
    """Breaks the keyframe file of `record` (chain position `index`) as `kind`; returns what was done."""
    path = writer.root / record["filename"]
    data = path.read_bytes()
    t = plan.seconds(record["timestamp"])
    if kind == "missing_jpeg":
        path.unlink()
        return "file deleted; its sample_data record remains"
    if kind == "truncated_jpeg":
        path.write_bytes(data[: len(data) * 2 // 5])
        return f"cut to {len(data) * 2 // 5} of {len(data)} bytes (no JPEG end marker)"
    if kind == "wrong_size_jpeg":
        mount = next(m for m in CAMERAS if m.channel == channel)
        img = cv2.resize(render_camera(plan, mount, t, _background(mount)), (IMAGE_W // 2, IMAGE_H // 2),
                         interpolation=cv2.INTER_AREA)
        _encode_jpeg(path, img)
        return f"image is {IMAGE_W // 2}x{IMAGE_H // 2}; the record says {IMAGE_W}x{IMAGE_H}"
    points = read_nuscenes_radar_pcd(path)
    if kind == "truncated_pcd":
        head = data.index(b"DATA binary\n") + len(b"DATA binary\n")
        keep = head + (len(data) - head) // 2 + 5  # mid-point cut
        path.write_bytes(data[:keep])
        return f"cut to {keep} of {len(data)} bytes ({len(points)} points in the header)"
    if kind == "nan_pcd":
        rows = [r for r in (1, 3, 5) if r < len(points)]
        floats = [i for i, name in enumerate(NUSCENES_RADAR_FIELDS) if name in
                  ("x", "y", "z", "rcs", "vx", "vy", "vx_comp", "vy_comp")]
        points[np.ix_(rows, floats)] = np.nan
        write_nuscenes_radar_pcd(path, points)
        return f"{len(rows)} rows with NaN float fields (rows {rows})"
    if kind == "empty_pcd":
        write_nuscenes_radar_pcd(path, np.zeros((0, 18), np.float32))
        return "empty cloud (one all-NaN point, as the devkit writes it)"
    mount = next(m for m in RADARS if m.channel == channel)
    extra = max(19 * len(points), 2600 - len(points))  # 20x, and more than the default max_radar_points
    big, _ = make_radar_sweep(plan, mount, t, writer.radar_rng(plan, mount, index),
                              extra_clutter=extra)
    write_nuscenes_radar_pcd(path, big)
    return f"{len(big)} points instead of {len(points)}"


# ---------------------------------------------------------------- entry points

def make_recording(out_dir: str | os.PathLike, scenes: int = 2, frames: int = 10, seed: int = 0,
                   faults: bool = False, version: str = "v1.0-mini") -> dict:
    """Writes a synthetic nuScenes-format recording to `out_dir` (the DATAROOT); returns a summary.

    scenes x frames keyframes at 2 Hz (cameras 12 Hz, radars 13 Hz as sweeps); `faults` adds
    FAULT_SCENE with one broken input per FAULT_KINDS entry, listed in DATAROOT/faults.json.
    Splits (DATAROOT/<version>/splits.json): SPLIT_MAIN (the normal scenes), SPLIT_FAULTS, SPLIT_ALL.
    """
    if scenes < 0 or frames < 1 or (scenes == 0 and not faults):
        raise ValueError(f"scenes={scenes}, frames={frames}: need frames >= 1 and at least one scene")
    start = time.perf_counter()
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    names = [f"scene-{i + 1:04d}" for i in range(scenes)]
    plans = [_plan_scene(seed, i, name, frames) for i, name in enumerate(names)]
    if faults:
        plans.append(_plan_scene(seed, scenes, FAULT_SCENE, frames))
    with ThreadPoolExecutor(max_workers=2) as pool:
        writer = _RecordingWriter(root, seed, pool)
        for plan in plans:
            writer.add_scene(plan)
        writer.flush()
    manifest = _apply_faults(writer, plans[-1]) if faults else []
    writer.write_tables(version)
    splits = {SPLIT_MAIN: names, SPLIT_ALL: [p.name for p in plans]}
    if faults:
        splits[SPLIT_FAULTS] = [FAULT_SCENE]
    (root / version / "splits.json").write_text(json.dumps(splits, indent=1))
    (root / "faults.json").write_text(json.dumps(manifest, indent=1))
    size = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
    return {"dataroot": str(root), "version": version, "scenes": [p.name for p in plans], "splits": splits,
            "faults": manifest, "num_samples": len(writer.tables["sample"]),
            "num_sample_data": len(writer.tables["sample_data"]),
            "num_annotations": len(writer.tables["sample_annotation"]),
            "bytes": size, "seconds": time.perf_counter() - start}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="sparc-make-recording",
        description="Write a small synthetic recording in nuScenes format (13 tables, splits.json, camera "
                    "JPEGs, radar .pcd sweeps, LIDAR_TOP keyframe files) that the official nuscenes-devkit "
                    f"loads. Splits: {SPLIT_MAIN}, {SPLIT_ALL} and, with --faults, {SPLIT_FAULTS}.")
    parser.add_argument("out_dir", metavar="OUT_DIR", help="the DATAROOT to write (created if missing)")
    parser.add_argument("--scenes", type=int, default=2, help="normal scenes (default: 2)")
    parser.add_argument("--frames", type=int, default=10, help="keyframes per scene at 2 Hz (default: 10)")
    parser.add_argument("--seed", type=int, default=0, help="random seed; same seed, same files (default: 0)")
    parser.add_argument("--faults", action="store_true",
                        help=f"add {FAULT_SCENE!r} with broken inputs ({', '.join(FAULT_KINDS)}), "
                             "listed in OUT_DIR/faults.json")
    parser.add_argument("--version", default="v1.0-mini", help="table folder name (default: v1.0-mini)")
    args = parser.parse_args(argv)
    try:
        info = make_recording(args.out_dir, args.scenes, args.frames, args.seed, args.faults, args.version)
    except ValueError as err:
        parser.error(str(err))
    print(f"wrote {len(info['scenes'])} scenes, {info['num_samples']} samples, {info['num_sample_data']} "
          f"sample_data, {info['num_annotations']} annotations, {len(info['faults'])} faults to "
          f"{info['dataroot']} ({info['bytes'] / 1e6:.1f} MB in {info['seconds']:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
