"""The generated world: a curved road with an ego and actors on it, and each sensor's capture times.
Pure numpy; rendering, the lidar and radar simulation read it (render.py, texture.py, lidar.py, radar.py).
The rig, the object classes and the fixed "slots" layouts of each recording format live in rig.py
(re-exported here: CAMERAS, RADARS, LIDAR, OBJECT_CLASSES, IMAGE_W, IMAGE_H, Mount, ObjectClass are the
nuScenes rig's); the ground plane and the ego's body motion in ground.py; unannotated scenery and
clutter in scenery.py. `plan_scene` applies a `randomise.Randomisation`: ground slope, ego pitch and
roll, the per-scene camera calibration (ScenePlan.fmt holds the jittered rig), yaw jitter and props.

Frames: global (x, y, z up), ego (x forward, y left, z up, origin on the ground under the ego), camera
(x right, y down, z forward), radar/lidar as mounted. Everything is deterministic for a seed.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sparc.synth.actors import Actor as Actor
from sparc.synth.actors import conflicts
from sparc.synth.ground import BodyMotion, Ground, draw_body, draw_ground
from sparc.synth.randomise import OFF, Randomisation, for_layout
from sparc.synth.rig import CAMERAS as CAMERAS
from sparc.synth.rig import IMAGE_H as IMAGE_H
from sparc.synth.rig import IMAGE_W as IMAGE_W
from sparc.synth.rig import LIDAR as LIDAR
from sparc.synth.rig import NUSCENES, Mount, RecordingFormat, jitter_rig
from sparc.synth.rig import OBJECT_CLASSES as OBJECT_CLASSES
from sparc.synth.rig import RADARS as RADARS
from sparc.synth.scenery import LANE_LINES as LANE_LINES
from sparc.synth.scenery import PROP_CLASSES as PROP_CLASSES
from sparc.synth.scenery import SHOULDERS as SHOULDERS
from sparc.synth.scenery import SIDEWALKS as SIDEWALKS
from sparc.synth.scenery import Footprint, clutter, scenery

KEYFRAME_HZ = 2.0  # samples (annotated keyframes) per second, in both formats
PRE_ROLL_S = 0.5  # radar sweeps recorded before the first keyframe (for multi-sweep accumulation)
_T0_US = 1533151603512404  # first keyframe of the first scene (2018-08-01, like nuScenes)


# ---------------------------------------------------------------- a curved road, ego, actors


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
    seed: int = 0  # the seed the plan was drawn from (per-sensor random streams derive from it)
    props: tuple[Actor, ...] = ()  # unannotated static objects: scenery and clutter (scenery.py)
    fmt: RecordingFormat = NUSCENES  # the recording format: its rig (jittered per scene), rates, classes
    ground: Ground = Ground()  # the ground plane everything stands on
    body: BodyMotion = BodyMotion()  # the ego's pitch and roll over the plane
    rand: Randomisation = OFF  # the knobs the scene was drawn with (the renderers read the appearance ones)

    def ego_pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """ego -> global rotation (3, 3) and translation (3,) at t seconds after the first keyframe: on the
        ground plane, x along the road, tilted with the plane and pitched and rolled by the body motion."""
        s = self.ego_speed * t
        xy = self.road.point(s)
        rot = self.ground.frame(float(self.road.heading_at(s))) @ self.body.matrix(t)
        return rot, np.array([xy[0], xy[1], float(self.ground.height(xy))])

    def level_pose(self, t: float) -> np.ndarray:
        """The ego's rotation at t without the body motion (the plane-aligned frame)."""
        return self.ground.frame(float(self.road.heading_at(self.ego_speed * t)))

    def ego_velocity(self, t: float) -> np.ndarray:
        h = float(self.road.heading_at(self.ego_speed * t))
        v = self.ego_speed * np.array([math.cos(h), math.sin(h), 0.0])
        v[2] = self.ground.grade[0] * v[0] + self.ground.grade[1] * v[1]
        return v

    def seconds(self, timestamp_us: int) -> float:
        return (timestamp_us - self.t0_us) * 1e-6

    def states(self, t: float) -> ActorStates:
        """Every actor's box and velocity at time t (the velocity is the exact time derivative)."""
        return _states(self.road, self.actors, t, self.ground)

    def prop_states(self) -> ActorStates:
        """The unannotated props' boxes (static)."""
        return _states(self.road, self.props, 0.0, self.ground)


def _states(road: Road, a: tuple[Actor, ...], t: float, ground: Ground) -> ActorStates:
    speed = np.array([x.speed for x in a], dtype=np.float64)
    lateral = np.array([x.lateral for x in a], dtype=np.float64)
    s = np.array([x.s0 for x in a], dtype=np.float64) + speed * t
    heading = road.heading_at(s)
    sizes = np.array([x.dims for x in a], dtype=np.float64).reshape(-1, 3)
    xy = road.point(s, lateral).reshape(-1, 2)  # (N, 2)
    z = ground.height(xy)[:, None] + sizes[:, 2:3] / 2.0  # (N, 1): boxes stand on the ground plane
    centres = np.concatenate([xy, z], axis=1)  # (N, 3)
    v = speed * (1.0 - road.curvature * lateral)
    vx, vy = v * np.cos(heading), v * np.sin(heading)
    vel = np.stack([vx, vy, ground.grade[0] * vx + ground.grade[1] * vy], axis=1)  # (N, 3)
    yaw = heading + np.array([x.yaw_offset for x in a], dtype=np.float64)
    return ActorStates(centres, yaw, vel, sizes)


LAYOUTS = ("slots", "random")


def plan_scene(
    seed: int,
    index: int,
    name: str,
    frames: int,
    layout: str = "slots",
    fmt: RecordingFormat = NUSCENES,
    rand: Randomisation | None = None,
) -> ScenePlan:
    """The road, ego speed and actors of scene `index` (`frames` keyframes at 2 Hz) for `seed`.

    layout "slots": the format's fixed `fmt.slots` arrangement with small jitter (tests and demos pin
    it); "random" (nuScenes only): random_actors (every class, sizes, speeds both ways, 5-60 m,
    occlusion). `rand` (default: the layout's preset, randomise.for_layout) adds the ground plane, the
    ego's body motion, the per-scene rig, yaw jitter, scenery and clutter; each draws from its own
    random stream, so turning one knob leaves the others' draws alone.
    """
    rand = for_layout(layout, rand)
    if layout == "random":
        plan = _plan_random(seed, index, name, frames, rand)
    else:
        plan = _plan_slots(seed, index, name, frames, fmt, rand)
    return _randomise(plan, rand)


def _plan_slots(
    seed: int, index: int, name: str, frames: int, fmt: RecordingFormat, rand: Randomisation
) -> ScenePlan:
    rng = np.random.default_rng([seed, index, 1])
    yaw_rng = np.random.default_rng([seed, index, 16])
    origin = (600.0 + (index * 547.31 + seed * 13.7) % 1200.0, 800.0 + (index * 311.93 + seed * 7.1) % 1000.0)
    speed = float(rng.uniform(*fmt.ego_speed))
    heading = float(rng.uniform(-math.pi, math.pi))
    road = Road(origin, heading, float(rng.uniform(-fmt.max_curvature, fmt.max_curvature)))
    t_mid = (frames - 1) / KEYFRAME_HZ / 2.0
    classes = fmt.class_by_name
    actors = []
    for cls_name, ahead, left, motion, slot_speed in fmt.slots:
        v = speed if slot_speed is None else slot_speed
        s_mid = speed * t_mid + ahead + float(rng.uniform(-1.0, 1.0))
        if motion == "across":
            yaw_offset = math.pi / 2.0
        elif v != 0.0:
            yaw_offset = math.pi if v < 0 else 0.0  # facing the way it moves
        else:
            yaw_offset = math.pi if rng.random() < 0.3 else 0.0  # parked either way round
        yaw_offset += _yaw_jitter(yaw_rng, rand, v != 0.0)
        actors.append(
            Actor(
                classes[cls_name],
                s_mid - v * t_mid,
                left + float(rng.uniform(-0.2, 0.2)),
                v,
                yaw_offset,
                motion,
                look=int(yaw_rng.integers(0, 2**31 - 1)),
            )
        )
    t0 = _T0_US + index * 3_600_000_000 + seed * 86_400_000_000
    log_name = f"synthetic-{seed}-{name}"
    return ScenePlan(index, name, log_name, t0, frames, road, speed, tuple(actors), seed, fmt=fmt)


def _yaw_jitter(rng: np.random.Generator, rand: Randomisation, moving: bool) -> float:
    """A yaw offset (radians) off the road's direction: small for moving actors, wide for parked ones."""
    sd = rand.yaw_jitter_deg if moving else rand.parked_yaw_deg
    return float(np.radians(sd) * rng.normal()) if sd > 0 else 0.0


def _randomise(plan: ScenePlan, rand: Randomisation) -> ScenePlan:
    """The plan with its ground plane, body motion, jittered rig and unannotated props."""
    ground = draw_ground(
        np.random.default_rng([plan.seed, plan.index, 17]), plan.road.origin, rand.ground_grade
    )
    body = draw_body(
        np.random.default_rng([plan.seed, plan.index, 18]), rand.body_pitch_deg, rand.body_roll_deg
    )
    fmt = jitter_rig(plan.fmt, np.random.default_rng([plan.seed, plan.index, 19]), rand)
    duration = (plan.frames - 1) / KEYFRAME_HZ
    travel = plan.ego_speed * duration
    props = list(plan.props)
    if rand.scenery and not props:
        props = scenery(np.random.default_rng([plan.seed, plan.index, 8]), travel)
    if rand.clutter > 0:
        placed = [(0.0, 0.0, plan.ego_speed, 2.6, 1.1), *(_footprint_of(a) for a in plan.actors)]
        t_range = (-PRE_ROLL_S - 0.1, duration + 0.1)
        span = (-50.0, travel + 50.0)
        rng = np.random.default_rng([plan.seed, plan.index, 9])
        props += clutter(rng, rand.clutter, rand.clutter_on_road, span, placed, t_range)
    return dataclasses.replace(plan, props=tuple(props), fmt=fmt, ground=ground, body=body, rand=rand)


def _footprint_of(a: Actor) -> Footprint:
    half_along, half_across = _footprint(a.cls.detection_name, a.dims, a.yaw_offset)
    return (a.s0, a.lateral, a.speed, half_along, half_across)


# ---------------------------------------------------------------- the random layout (training data)


# nuScenes-like size priors: mean and standard deviation of w, l, h (m) per class.
SIZE_PRIORS = {
    "car": ((1.95, 4.62, 1.73), (0.12, 0.35, 0.15)),
    "truck": ((2.51, 6.93, 2.84), (0.25, 1.4, 0.45)),
    "construction_vehicle": ((2.85, 6.37, 3.19), (0.35, 1.2, 0.5)),
    "bus": ((2.94, 11.1, 3.47), (0.12, 0.9, 0.25)),
    "trailer": ((2.9, 12.3, 3.87), (0.2, 1.8, 0.35)),
    "barrier": ((2.53, 0.5, 0.98), (0.35, 0.08, 0.1)),
    "motorcycle": ((0.77, 2.11, 1.47), (0.1, 0.2, 0.12)),
    "bicycle": ((0.6, 1.7, 1.28), (0.08, 0.15, 0.1)),
    "pedestrian": ((0.67, 0.73, 1.77), (0.08, 0.1, 0.12)),
    "traffic_cone": ((0.41, 0.41, 1.07), (0.05, 0.05, 0.12)),
}
# Extra actors beyond one of each class are drawn with these weights.
_CLASS_WEIGHTS = {
    "car": 0.34,
    "pedestrian": 0.2,
    "truck": 0.06,
    "bus": 0.035,
    "trailer": 0.03,
    "construction_vehicle": 0.03,
    "barrier": 0.1,
    "traffic_cone": 0.1,
    "motorcycle": 0.045,
    "bicycle": 0.06,
}
_VEHICLES = ("car", "truck", "bus", "trailer", "construction_vehicle", "motorcycle")


def _footprint(cls_name: str, size, yaw_offset: float) -> tuple[float, float]:
    """Half extents (along, across the road) of a box footprint."""
    width, length, _ = size
    if cls_name in ("pedestrian", "traffic_cone"):
        r = math.hypot(width, length) / 2.0
        return r, r
    if abs(math.sin(yaw_offset)) > 0.7:
        return width / 2.0, length / 2.0
    return length / 2.0, width / 2.0


def _role(rng: np.random.Generator, name: str, ego_speed: float, lanes: dict[float, float]):
    """(lateral, speed, yaw_offset, motion) of a new actor of class `name`."""
    u = rng.random()
    if name in _VEHICLES and (u < 0.6 or name == "bus" and u < 0.8):
        lane = float(rng.choice(list(lanes)))
        v = lanes[lane] * (0.35 if name == "construction_vehicle" else 1.0)
        return lane + rng.uniform(-0.3, 0.3), v, (math.pi if v < 0 else 0.0), "moving"
    if name in _VEHICLES:  # parked (or stopped) on a shoulder, either way round
        lo, hi = SHOULDERS[int(rng.integers(0, 2))]
        return (
            (lo + hi) / 2.0 + rng.uniform(-0.2, 0.2),
            0.0,
            (math.pi if rng.random() < 0.4 else 0.0),
            "parked",
        )
    if name == "bicycle":
        lo, hi = SHOULDERS[int(rng.integers(0, 2))] if u < 0.75 else SIDEWALKS[int(rng.integers(0, 2))]
        v = rng.uniform(2.5, 6.5) * rng.choice([-1.0, 1.0]) if u < 0.75 else 0.0
        return rng.uniform(lo + 0.4, hi - 0.4), v, (math.pi if v < 0 else 0.0), "moving" if v else "parked"
    if name == "pedestrian":
        lo, hi = SIDEWALKS[int(rng.integers(0, 2))]
        v = rng.uniform(0.7, 1.9) * rng.choice([-1.0, 1.0]) if u < 0.65 else 0.0
        yaw = (math.pi if v < 0 else 0.0) if v else rng.uniform(-math.pi, math.pi)
        return rng.uniform(lo + 0.4, hi - 0.4), v, yaw, "moving" if v else "standing"
    if name == "traffic_cone":
        lateral = float(rng.choice(LANE_LINES)) + rng.uniform(-0.4, 0.4)
        return lateral, 0.0, rng.uniform(-math.pi, math.pi), "static"
    side = SHOULDERS[int(rng.integers(0, 2))]  # barrier: a line along a shoulder's outer edge
    lateral = (side[0] + 0.5 if side[0] < 0 else side[1] - 0.5) + rng.uniform(-0.3, 0.3)
    return lateral, 0.0, math.pi / 2.0 + rng.normal(0.0, 0.05), "across"


def _plan_random(seed: int, index: int, name: str, frames: int, rand: Randomisation) -> ScenePlan:
    """A scene with random actors (all 10 classes, nuScenes size priors, 5-60 m away, both directions);
    `plan_scene(..., layout="random")` adds the scenery."""
    rng = np.random.default_rng([seed, index, 7])
    yaw_rng = np.random.default_rng([seed, index, 16])
    origin = (600.0 + (index * 547.31 + seed * 13.7) % 1200.0, 800.0 + (index * 311.93 + seed * 7.1) % 1000.0)
    ego_speed = 0.0 if rng.random() < 0.08 else float(rng.uniform(3.0, 12.0))
    road = Road(origin, float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(-0.008, 0.008)))
    duration = (frames - 1) / KEYFRAME_HZ
    t_mid, t_range = duration / 2.0, (-PRE_ROLL_S - 0.1, duration + 0.1)
    lanes = {
        0.0: ego_speed,
        -3.5: max(0.0, ego_speed + float(rng.uniform(-4.0, 5.0))),
        3.5: -float(rng.uniform(3.0, 13.0)),
        7.0: -float(rng.uniform(3.0, 13.0)),
    }
    placed = [(0.0, 0.0, ego_speed, 2.6, 1.1)]  # the ego itself
    names = list(SIZE_PRIORS)
    extra = int(rng.integers(14, 34))
    names += list(rng.choice(list(_CLASS_WEIGHTS), extra, p=np.array(list(_CLASS_WEIGHTS.values())) / 1.0))
    actors = []
    for cls_name in names:
        mean, sd = SIZE_PRIORS[cls_name]
        size = tuple(float(max(0.15, m + s * rng.normal())) for m, s in zip(mean, sd))
        for _ in range(25):
            lateral, v, yaw_offset, motion = _role(rng, cls_name, ego_speed, lanes)
            ahead = float(rng.uniform(-58.0, 58.0))
            if not 5.0 <= math.hypot(ahead, lateral) <= 60.0:
                continue
            s_mid = ego_speed * t_mid + ahead
            s0 = s_mid - v * t_mid
            if motion in ("moving", "parked"):
                yaw_offset += _yaw_jitter(yaw_rng, rand, motion == "moving")
            ha, hc = _footprint(cls_name, size, yaw_offset)
            cand = (s0, float(lateral), float(v), ha, hc)
            if not conflicts(cand, placed, t_range):
                placed.append(cand)
                look = int(rng.integers(0, 2**31 - 1))
                actors.append(
                    Actor(
                        OBJECT_CLASSES[cls_name],
                        s0,
                        float(lateral),
                        float(v),
                        float(yaw_offset),
                        motion,
                        size,
                        look,
                    )
                )
                break
    t0 = _T0_US + index * 3_600_000_000 + seed * 86_400_000_000
    return ScenePlan(
        index, name, f"synthetic-{seed}-{name}", t0, frames, road, ego_speed, tuple(actors), seed
    )


# Unit box corners (8, 3), index = 4 * ix + 2 * iy + iz; box x along the length, y along the width.
_UNIT_CORNERS = np.array([[sx, sy, sz] for sx in (0.5, -0.5) for sy in (0.5, -0.5) for sz in (0.5, -0.5)])


def box_corners(states: ActorStates) -> np.ndarray:
    """(N, 8, 3) global corners of every actor's box."""
    local = _UNIT_CORNERS[None] * states.sizes[:, None, [1, 0, 2]]  # (N, 8, 3): l, w, h
    c, s = np.cos(states.yaws)[:, None], np.sin(states.yaws)[:, None]  # (N, 1)
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return np.stack([x, y, local[..., 2]], axis=-1) + states.centres[:, None, :]  # (N, 8, 3)


def world_to_sensor(plan: ScenePlan, mount: Mount, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) mapping global points p to the sensor's coordinates R @ p + t at time t."""
    r_e, t_e = plan.ego_pose(t)
    r_s = r_e @ mount.rotation
    t_s = r_e @ np.array(mount.translation) + t_e
    return r_s.T, -r_s.T @ t_s


# ---------------------------------------------------------------- sensor timelines


@dataclass(frozen=True)
class Capture:
    """One sample_data record to be: channel, timestamp, keyframe flag, the sample it belongs to."""

    channel: str
    timestamp: int
    is_key_frame: bool
    sample_index: int  # the keyframe's sample, or for a sweep the next keyframe's sample


def camera_captures(plan: ScenePlan, cam_index: int, sweeps: bool = True) -> list[Capture]:
    """At the format's camera rate (nuScenes 12 Hz: every keyframe followed by 5 sweeps, 6 periods = one
    keyframe interval of 0.5 s; TruckScenes 10 Hz: 4 sweeps), keyframes offset per camera. sweeps=False:
    the keyframes only (training reads keyframe images only; the sweeps are most of a scene's renders)."""
    fmt = plan.fmt
    per_key = int(round(fmt.camera_hz / KEYFRAME_HZ)) if sweeps else 1
    offset = fmt.camera_offsets_ms[cam_index] * 1000.0
    channel = fmt.cameras[cam_index].channel
    caps = []
    for k in range(plan.frames):
        for j in range(per_key if k < plan.frames - 1 else 1):
            t_us = plan.t0_us + round(k * 1e6 / KEYFRAME_HZ + j * 1e6 / fmt.camera_hz + offset)
            caps.append(Capture(channel, t_us, j == 0, k if j == 0 else k + 1))
    return caps


def radar_captures(plan: ScenePlan, radar_index: int) -> list[Capture]:
    """Free-running at the format's radar rate (nuScenes 13 Hz, TruckScenes 20 Hz) with a per-radar
    phase; the keyframe is the sweep nearest each sample time."""
    period = 1e6 / plan.fmt.radar_hz
    start = -PRE_ROLL_S * 1e6 + (radar_index * 0.173 + 0.05) * period
    n = int(((plan.frames - 1) / KEYFRAME_HZ * 1e6 - start) / period) + 2
    times = start + np.arange(n) * period
    keys = {int(np.argmin(np.abs(times - k * 1e6 / KEYFRAME_HZ))): k for k in range(plan.frames)}
    channel = plan.fmt.radars[radar_index].channel
    caps = []
    for i in range(max(keys) + 1):
        sample = keys.get(i, next((k for j, k in sorted(keys.items()) if j > i), 0))
        caps.append(Capture(channel, plan.t0_us + round(times[i]), i in keys, sample))
    return caps


def lidar_captures(plan: ScenePlan) -> list[Capture]:
    """One keyframe of the format's lidar (LIDAR_TOP, LIDAR_LEFT) per sample, at the sample time."""
    channel = plan.fmt.lidar.channel
    return [Capture(channel, plan.t0_us + round(k * 1e6 / KEYFRAME_HZ), True, k) for k in range(plan.frames)]
