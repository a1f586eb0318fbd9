"""The tables of a generated recording (the 13 nuScenes ones, or the 14 TruckScenes ones) and the data
files their records point at.

`RecordingWriter` builds the tables scene by scene (tokens are md5 hashes of the seed and a record's
identity, so the same seed gives the same tokens), writes each sample_data file as it goes (camera JPEGs
encoded on a thread pool, radar .pcd sweeps, lidar keyframe files), then `write_tables` writes
DATAROOT/<version>/*.json and `write_splits` the splits.json the runtime's `--split` reads. The format
(rig.RecordingFormat) decides the sensors, the tables and the file layouts: TruckScenes recordings have
no log or map table, ego_motion_cabin / ego_motion_chassis records beside every ego pose, an empty
weather_annotation table, radar PCDs with the 4D fields and lidar PCDs with x y z intensity timestamp.
"""

from __future__ import annotations

import hashlib
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from sparc.calib.rotation import matrix_to_quat, yaw_quat
from sparc.runtime.io.nuscenes import NUSCENES_TABLES
from sparc.runtime.io.pcd import write_nuscenes_radar_pcd, write_pcd_fields
from sparc.synth.errors import RecordingArgumentError
from sparc.synth.lidar import lidar_hits
from sparc.synth.radar import make_4d_radar_sweep, make_radar_sweep
from sparc.synth.render import FlatRenderer, encode_jpeg
from sparc.synth.rig import NUSCENES, RecordingFormat
from sparc.synth.texture import TexturedRenderer
from sparc.synth.world import (
    KEYFRAME_HZ,
    Actor,
    ActorStates,
    Capture,
    Mount,
    ScenePlan,
    camera_captures,
    lidar_captures,
    radar_captures,
    world_to_sensor,
)

TABLES = NUSCENES_TABLES  # the 13 tables the runtime reader (and the devkit) loads
STYLES = ("flat", "textured")  # camera image styles: render.py, texture.py
VISIBILITIES = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))


def _quat(rot: np.ndarray) -> list[float]:
    return [float(v) for v in matrix_to_quat(rot)]


def attribute(actor: Actor) -> str | None:
    """The nuScenes attribute rule: moving above 0.2 m/s, else parked / stopped / standing / no rider;
    TruckScenes' traffic signs are pole mounted, its animals have no attribute."""
    name, moving = actor.cls.detection_name, abs(actor.speed) > 0.2
    if name in ("barrier", "traffic_cone", "animal"):
        return None
    if name == "traffic_sign":
        return "traffic_sign.pole_mounted"
    if name == "pedestrian":
        return "pedestrian.moving" if moving else "pedestrian.standing"
    if name in ("bicycle", "motorcycle"):
        return "cycle.with_rider" if moving else "cycle.without_rider"
    if moving:
        return "vehicle.moving"
    return "vehicle.stopped" if name == "bus" else "vehicle.parked"


def visibility(distance: float) -> str:
    """The visibility token of an object `distance` metres from the ego (nearer = more visible)."""
    return "4" if distance < 20 else "3" if distance < 35 else "2" if distance < 50 else "1"


def visibility_of_fraction(frac: float) -> str:
    """The visibility token of an object whose silhouettes are `frac` visible (nuScenes' 0-40 ... 80-100 %)."""
    return "1" if frac < 0.4 else "2" if frac < 0.6 else "3" if frac < 0.8 else "4"


def _euler(rot: np.ndarray) -> tuple[float, float, float]:
    """(yaw, pitch, roll) radians of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = float(np.arcsin(np.clip(-rot[2, 0], -1.0, 1.0)))
    return float(np.arctan2(rot[1, 0], rot[0, 0])), pitch, float(np.arctan2(rot[2, 1], rot[2, 2]))


def points_in_footprints(xy: np.ndarray, st: ActorStates) -> np.ndarray:
    """(N,) int64: how many of the global points xy (n, 2) lie in each box's footprint (height ignored:
    a radar's points lie in its scan plane, which tilts with the ego)."""
    off = xy[:, None, :] - st.centres[None, :, :2]  # (n, N, 2)
    c, s = np.cos(st.yaws), np.sin(st.yaws)
    along = off[..., 0] * c + off[..., 1] * s  # (n, N) box frame
    across = -off[..., 0] * s + off[..., 1] * c
    inside = (np.abs(along) <= st.sizes[:, 1] / 2) & (np.abs(across) <= st.sizes[:, 0] / 2)
    return inside.sum(axis=0).astype(np.int64)


class RecordingWriter:
    """Builds the format's tables scene by scene and writes the data files (JPEG encoding on a thread
    pool). Every scene added must be planned for the writer's format."""

    def __init__(
        self,
        root: Path,
        seed: int,
        pool: ThreadPoolExecutor,
        style: str = "flat",
        fmt: RecordingFormat = NUSCENES,
        camera_sweeps: bool = True,  # False: camera images at keyframes only (no 12 Hz sweeps)
    ) -> None:
        if style not in fmt.styles:
            raise RecordingArgumentError(
                f"style {style!r}: the {fmt.name} format is drawn in {fmt.styles}; pick one of those"
            )
        self.root, self.seed, self.pool, self.style, self.fmt = root, seed, pool, style, fmt
        self.camera_sweeps = camera_sweeps
        self.renderer: TexturedRenderer | FlatRenderer | None = None
        # (scene, sample index) -> per actor (visible px, silhouette px) over the keyframe images
        self.seen: dict[tuple[str, int], np.ndarray] = {}
        # (scene, sample index) -> per actor the lidar rays that stop on it (lidar.lidar_hits)
        self.lidar_counts: dict[tuple[str, int], np.ndarray] = {}
        self.tables: dict[str, list[dict]] = {name: [] for name in fmt.tables}
        self.pending: list = []
        # (scene, channel, sample index) -> (keyframe sample_data record, its index in the channel's chain)
        self.key_records: dict[tuple[str, str, int], tuple[dict, int]] = {}
        self._static_tables()

    def tok(self, *parts: object) -> str:
        """A deterministic 32-hex token (like nuScenes') for the seed and a record's identity."""
        return hashlib.md5("/".join(str(p) for p in (self.seed, *parts)).encode()).hexdigest()

    def _static_tables(self) -> None:
        t = self.tables
        for i, c in enumerate(self.fmt.classes):
            record = {
                "token": self.tok("category", c.category),
                "name": c.category,
                "description": f"synthetic {c.detection_name}",
            }
            if self.fmt.category_index:
                record["index"] = i
            t["category"].append(record)
        for name in self.fmt.attributes:
            t["attribute"].append({"token": self.tok("attribute", name), "name": name, "description": name})
        for token, level in VISIBILITIES:
            t["visibility"].append({"token": token, "level": level, "description": f"visibility {level}"})
        for m in self.fmt.mounts:
            t["sensor"].append(
                {"token": self.tok("sensor", m.channel), "channel": m.channel, "modality": m.modality}
            )

    def add_scene(self, plan: ScenePlan) -> None:
        if plan.fmt.name != self.fmt.name:
            raise RecordingArgumentError(
                f"scene {plan.name} is planned for {plan.fmt.name}, the writer writes {self.fmt.name}: "
                f"plan it with plan_scene(..., fmt=writer.fmt)"
            )
        self.renderer = TexturedRenderer(plan) if self.style == "textured" else FlatRenderer(plan)
        log_token = ""  # TruckScenes: no log table, the scene's log_token is always empty
        if "log" in self.tables:
            log_token = self.tok("log", plan.name)
            self.tables["log"].append(
                {
                    "token": log_token,
                    "logfile": plan.log_name,
                    "vehicle": "synthetic",
                    "date_captured": "2018-08-01",
                    "location": "synthetic",
                }
            )
        sample_tokens = [self.tok("sample", plan.name, k) for k in range(plan.frames)]
        for k, token in enumerate(sample_tokens):
            self.tables["sample"].append(
                {
                    "token": token,
                    "timestamp": plan.t0_us + round(k * 1e6 / KEYFRAME_HZ),
                    "prev": sample_tokens[k - 1] if k > 0 else "",
                    "next": sample_tokens[k + 1] if k + 1 < plan.frames else "",
                    "scene_token": self.tok("scene", plan.name),
                }
            )
        radar_counts = np.zeros((plan.frames, len(plan.actors)), np.int64)
        for i, mount in enumerate(plan.fmt.cameras):  # the scene's (jittered) rig
            self._add_chain(
                plan, mount, camera_captures(plan, i, self.camera_sweeps), sample_tokens, radar_counts
            )
        for i, mount in enumerate(plan.fmt.radars):
            self._add_chain(plan, mount, radar_captures(plan, i), sample_tokens, radar_counts)
        self._add_chain(plan, plan.fmt.lidar, lidar_captures(plan), sample_tokens, radar_counts)
        self._add_annotations(plan, sample_tokens, radar_counts)
        description = (
            f"synthetic drive, {len(plan.actors)} objects, {len(plan.props)} props, seed {self.seed}"
        )
        self.tables["scene"].append(
            {
                "token": self.tok("scene", plan.name),
                "log_token": log_token,
                "nbr_samples": plan.frames,
                "first_sample_token": sample_tokens[0],
                "last_sample_token": sample_tokens[-1],
                "name": plan.name,
                "description": self.fmt.scene_tags or description,
            }
        )

    def _add_chain(
        self,
        plan: ScenePlan,
        mount: Mount,
        caps: list[Capture],
        sample_tokens: list[str],
        radar_counts: np.ndarray,
    ) -> None:
        cs_token = self.tok("calibrated_sensor", plan.name, mount.channel)
        self.tables["calibrated_sensor"].append(
            {
                "token": cs_token,
                "sensor_token": self.tok("sensor", mount.channel),
                "translation": list(mount.translation),
                "rotation": _quat(mount.rotation),
                "camera_intrinsic": mount.camera_matrix.tolist() if mount.intrinsic else [],
            }
        )
        tokens = [self.tok("sample_data", plan.name, mount.channel, i) for i in range(len(caps))]
        camera = mount.modality == "camera"
        for i, cap in enumerate(caps):
            t = plan.seconds(cap.timestamp)
            rot, trans = plan.ego_pose(t)
            self.tables["ego_pose"].append(
                {
                    "token": tokens[i],
                    "timestamp": cap.timestamp,
                    "rotation": _quat(rot),
                    "translation": trans.tolist(),
                }
            )
            if "ego_motion_chassis" in self.tables:
                self._add_ego_motion(plan, tokens[i], cap.timestamp, t)
            ext = {"camera": "jpg", "radar": "pcd", "lidar": self.fmt.lidar_ext}[mount.modality]
            folder = "samples" if cap.is_key_frame else "sweeps"
            filename = f"{folder}/{mount.channel}/{plan.log_name}__{mount.channel}__{cap.timestamp}.{ext}"
            record = {
                "token": tokens[i],
                "sample_token": sample_tokens[cap.sample_index],
                "ego_pose_token": tokens[i],
                "calibrated_sensor_token": cs_token,
                "timestamp": cap.timestamp,
                "fileformat": ext.split(".")[0],
                "is_key_frame": cap.is_key_frame,
                "height": mount.image_size[1] if camera else 0,
                "width": mount.image_size[0] if camera else 0,
                "filename": filename,
                "prev": tokens[i - 1] if i > 0 else "",
                "next": tokens[i + 1] if i + 1 < len(caps) else "",
            }
            self.tables["sample_data"].append(record)
            if cap.is_key_frame:
                self.key_records[(plan.name, mount.channel, cap.sample_index)] = (record, i)
            self._write_data(plan, mount, i, t, self.root / filename, cap, radar_counts)

    def _write_data(self, plan, mount, index, t, path: Path, cap, radar_counts) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        if mount.modality == "camera":
            cam = plan.fmt.cameras.index(mount)
            rng = np.random.default_rng([plan.seed, plan.index, 3, cam, index])
            img, seen = self.renderer.render(
                mount, t, rng, visibility=cap.is_key_frame and plan.rand.evidence
            )
            if seen is not None:
                key = (plan.name, cap.sample_index)
                self.seen[key] = self.seen.get(key, 0) + seen
            while len(self.pending) >= 6:  # bound the images waiting for the encoder
                self.pending.pop(0).result()
            self.pending.append(self.pool.submit(encode_jpeg, path, img))
        elif mount.modality == "radar":
            rng = self.radar_rng(plan, mount, index)
            if self.fmt.radar_fields == "truckscenes":
                fields, _ = make_4d_radar_sweep(plan, mount, t, rng)
                write_pcd_fields(path, fields)
                xyz = np.stack([fields["x"], fields["y"], fields["z"]], axis=1)
            else:
                points, _ = make_radar_sweep(plan, mount, t, rng)
                write_nuscenes_radar_pcd(path, points)
                xyz = points[:, :3]
            if cap.is_key_frame:
                rot, trans = world_to_sensor(plan, mount, t)
                xy = ((xyz.astype(np.float64) - trans) @ rot)[:, :2]  # (n, 2) global
                radar_counts[cap.sample_index] += points_in_footprints(xy, plan.states(t))
        else:
            if plan.rand.evidence:
                self.lidar_counts[(plan.name, cap.sample_index)] = lidar_hits(plan, mount, t)
            self._write_lidar(plan, mount, t, path, cap.timestamp)

    def _write_lidar(self, plan: ScenePlan, mount: Mount, t: float, path: Path, timestamp: int) -> None:
        """A lidar keyframe file with one point at each object's centre (the devkit only needs the file)."""
        rot, trans = world_to_sensor(plan, mount, t)
        centres = (plan.states(t).centres @ rot.T + trans).astype(np.float32)  # (n, 3) lidar frame
        n = len(centres)
        if self.fmt.lidar_ext == "pcd":  # TruckScenes: named fields, per-point timestamps (us)
            cols = {"x": centres[:, 0], "y": centres[:, 1], "z": centres[:, 2]}
            cols |= {"intensity": np.full(n, 50.0, np.float32), "timestamp": np.full(n, timestamp, np.uint64)}
            write_pcd_fields(path, cols)
            return
        pts = np.concatenate([centres, np.full((n, 1), 50.0), np.zeros((n, 1))], 1)
        path.write_bytes(pts.astype(np.float32).tobytes())  # (n, 5): x y z intensity ring

    def _add_ego_motion(self, plan: ScenePlan, pose_token: str, timestamp: int, t: float) -> None:
        """ego_motion_chassis and ego_motion_cabin records at an ego pose's time (TruckScenes): the
        vehicle-frame velocity and acceleration of driving the road's arc at constant speed, the pose's
        yaw, pitch and roll with their rates; the cabin moves with the chassis (no cabin suspension)."""
        v, k = plan.ego_speed, plan.road.curvature
        (yaw, pitch, roll), h = _euler(plan.ego_pose(t)[0]), 1e-3
        ahead, behind = _euler(plan.ego_pose(t + h)[0]), _euler(plan.ego_pose(t - h)[0])
        motion = {"vx": v, "vy": 0.0, "vz": 0.0, "ax": 0.0, "ay": v * v * k, "az": 0.0}
        motion |= {"yaw": yaw, "pitch": pitch, "roll": roll, "yaw_rate": v * k}
        motion |= {
            "pitch_rate": (ahead[1] - behind[1]) / (2 * h),
            "roll_rate": (ahead[2] - behind[2]) / (2 * h),
        }
        for table in ("ego_motion_chassis", "ego_motion_cabin"):
            record = {"token": self.tok(table, pose_token), "timestamp": timestamp, **motion}
            self.tables[table].append(record)

    def radar_rng(self, plan: ScenePlan, mount: Mount, index: int) -> np.random.Generator:
        """The generator of sweep `index` of radar `mount` (the faults scene re-draws a sweep with it)."""
        return np.random.default_rng([plan.seed, plan.index, 2, self.fmt.radars.index(mount), index])

    def _add_annotations(self, plan: ScenePlan, sample_tokens: list[str], radar_counts: np.ndarray) -> None:
        """sample_annotation and instance records. With Randomisation.evidence as nuScenes annotates:
        visibility from the rendered occlusion over all cameras, num_lidar_pts from the lidar ray-cast,
        num_radar_pts from the keyframe sweeps' returns inside the box; a box with neither is left out
        (an instance's chain links the samples it is kept in). Without it every box is annotated."""
        evidence = [self._evidence(plan, k, radar_counts[k]) for k in range(plan.frames)]
        for a_idx, actor in enumerate(plan.actors):
            kept = [k for k in range(plan.frames) if evidence[k][1][a_idx] + evidence[k][2][a_idx] > 0]
            if not kept:
                continue
            inst = self.tok("instance", plan.name, a_idx)
            anns = [self.tok("sample_annotation", plan.name, a_idx, k) for k in kept]
            attr = attribute(actor)
            for j, k in enumerate(kept):
                st = plan.states(k / KEYFRAME_HZ)
                vis, lidar, radar = evidence[k]
                self.tables["sample_annotation"].append(
                    {
                        "token": anns[j],
                        "sample_token": sample_tokens[k],
                        "instance_token": inst,
                        "visibility_token": vis[a_idx],
                        "attribute_tokens": [self.tok("attribute", attr)] if attr else [],
                        "translation": st.centres[a_idx].tolist(),
                        "size": list(actor.dims),
                        "rotation": yaw_quat(float(st.yaws[a_idx])),
                        "prev": anns[j - 1] if j > 0 else "",
                        "next": anns[j + 1] if j + 1 < len(kept) else "",
                        "num_lidar_pts": int(lidar[a_idx]),
                        "num_radar_pts": int(radar[a_idx]),
                    }
                )
            self.tables["instance"].append(
                {
                    "token": inst,
                    "category_token": self.tok("category", actor.cls.category),
                    "nbr_annotations": len(kept),
                    "first_annotation_token": anns[0],
                    "last_annotation_token": anns[-1],
                }
            )

    def _evidence(
        self, plan: ScenePlan, k: int, radar: np.ndarray
    ) -> tuple[list[str], np.ndarray, np.ndarray]:
        """Per actor at keyframe k: visibility token, num_lidar_pts, num_radar_pts."""
        st = plan.states(k / KEYFRAME_HZ)
        if plan.rand.evidence:
            seen = self.seen.get((plan.name, k), np.zeros((len(plan.actors), 2)))
            frac = np.divide(seen[:, 0], seen[:, 1], out=np.zeros(len(seen)), where=seen[:, 1] > 0)
            lidar = self.lidar_counts.get((plan.name, k), np.zeros(len(plan.actors), np.int64))
            return [visibility_of_fraction(float(f)) for f in frac], lidar, radar
        dist = np.linalg.norm(st.centres[:, :2] - plan.ego_pose(k / KEYFRAME_HZ)[1][:2], axis=1)
        w, h = st.sizes[:, 0], st.sizes[:, 2]
        lidar = np.maximum(1, (4000.0 * w * h / np.maximum(dist, 1.0) ** 2).astype(np.int64))
        return [visibility(float(d)) for d in dist], lidar, radar

    def flush(self) -> None:
        """Waits for every JPEG still being encoded."""
        for fut in self.pending:
            fut.result()
        self.pending.clear()

    def write_tables(self, version: str) -> None:
        """Writes DATAROOT/<version>/<table>.json for every table of the format (nuScenes: 13, with the
        map table's placeholder image; TruckScenes: 14)."""
        if "map" in self.tables:
            self._write_map()
        out = self.root / version
        out.mkdir(parents=True, exist_ok=True)
        for name in self.fmt.tables:
            (out / f"{name}.json").write_text(json.dumps(self.tables[name], indent=0))

    def _write_map(self) -> None:
        map_token = self.tok("map")
        map_file = self.root / "maps" / f"{map_token}.png"
        map_file.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(map_file), np.full((16, 16), 128, np.uint8))
        self.tables["map"] = [
            {
                "token": map_token,
                "log_tokens": [r["token"] for r in self.tables["log"]],
                "category": "semantic_prior",
                "filename": f"maps/{map_token}.png",
            }
        ]


def write_splits(root: Path, version: str, splits: dict[str, list[str]]) -> None:
    """DATAROOT/<version>/splits.json: split name -> scene names."""
    (root / version / "splits.json").write_text(json.dumps(splits, indent=1))
