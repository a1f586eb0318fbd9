"""The Foxglove messages of the live view (`foxglove.FoxgloveSink`), one builder per message kind: each
takes foxglove-sdk's `messages` module as `m` (imported by the sink on first use: the extra is optional)
and a frame's records or boxes, and returns the message its channel logs (the channels and what each
shows: the sink's module docstring)."""

from __future__ import annotations

import cv2
import numpy as np

from sparc.calib import matrix_to_quat
from sparc.runtime.preprocess.camera import jpeg_size
from sparc.runtime.viz.render import CLASS_BGR, box_corners, boxes_of, camera_segments

RADAR_FIELDS = ("x", "y", "z", "rcs", "radial_velocity")  # the point cloud's float32 fields, in order
_GREY = (200, 200, 200)  # the colour of a class without one of its own


def _stamp(m, us: int):
    return m.Timestamp(int(us) // 1_000_000, (int(us) % 1_000_000) * 1000)


def _rgba(m, name: str, a: float = 1.0):
    b, g, r = CLASS_BGR.get(str(name), _GREY)
    return m.Color(r=r / 255, g=g / 255, b=b / 255, a=a)


def _quat(m, wxyz):
    w, x, y, z = (float(v) for v in wxyz)
    return m.Quaternion(x=x, y=y, z=z, w=w)


def _pose(m, xyz, wxyz):
    return m.Pose(
        position=m.Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])), orientation=_quat(m, wxyz)
    )


def frame_transforms(m, frame, map_frame: str, base_frame: str):
    """FrameTransforms: map -> base_link (the ego pose), base_link -> every sensor of the frame."""

    def tf(us, parent, child, mat):
        return m.FrameTransform(
            timestamp=_stamp(m, us),
            parent_frame_id=parent,
            child_frame_id=child,
            translation=m.Vector3(x=float(mat[0, 3]), y=float(mat[1, 3]), z=float(mat[2, 3])),
            rotation=_quat(m, matrix_to_quat(mat[:3, :3])),
        )

    us = frame.timestamp_us
    out = [tf(us, map_frame, base_frame, frame.ego2global)]
    sensors = {r.channel: r.sensor2ego for r in [*frame.cameras, *frame.radars] if r is not None}
    out += [tf(us, base_frame, ch, mat) for ch, mat in sorted(sensors.items())]
    return m.FrameTransforms(transforms=out)


def _box_entity(m, ident: str, box: dict, name: str, label: str, us: int, frame_id: str):
    """A SceneEntity: the box's cube (x along its heading: length), velocity arrow and label."""
    (x, y, z), (w, length, h) = box["translation"], box["size"]
    vx, vy = (float(v) for v in box.get("velocity", (0.0, 0.0))[:2])
    heading = np.arctan2(vy, vx)
    arrow_q = (np.cos(heading / 2), 0.0, 0.0, np.sin(heading / 2))  # yaw about z
    return m.SceneEntity(
        timestamp=_stamp(m, us),
        frame_id=frame_id,
        id=ident,
        cubes=[
            m.CubePrimitive(
                pose=_pose(m, (x, y, z), box["rotation"]),
                size=m.Vector3(x=float(length), y=float(w), z=float(h)),
                color=_rgba(m, name, 0.5),
            )
        ],
        arrows=[
            m.ArrowPrimitive(
                pose=_pose(m, (x, y, z), arrow_q),
                shaft_length=float(np.hypot(vx, vy)),
                shaft_diameter=0.1,
                head_length=0.3,
                head_diameter=0.25,
                color=_rgba(m, name),
            )
        ],
        texts=[
            m.TextPrimitive(
                pose=_pose(m, (x, y, z + h / 2 + 0.5), (1.0, 0.0, 0.0, 0.0)),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=_rgba(m, name),
                text=label,
            )
        ],
    )


def scene_update(m, us: int, entities: list, frame_id: str):
    """SceneUpdate: every entity of the previous frame deleted, then this frame's."""
    gone = m.SceneEntityDeletion(timestamp=_stamp(m, us), type=m.SceneEntityDeletionType.All)
    return m.SceneUpdate(deletions=[gone], entities=entities)


def detection_entities(m, us: int, rows: list[tuple[int, dict]], frame_id: str) -> list:
    """Entities "det-<i>" of the shown submission boxes (i: index in the frame's results)."""
    return [
        _box_entity(
            m,
            f"det-{i}",
            b,
            b["detection_name"],
            f"{b['detection_name']} {b['detection_score']:.2f}",
            us,
            frame_id,
        )
        for i, b in rows
    ]


def track_entities(m, us: int, tracks: list[dict], frame_id: str) -> list:
    """Entities "track-<id>" of the frame's tracks, labelled with the track id."""
    return [
        _box_entity(
            m,
            f"track-{t['tracking_id']}",
            t,
            t["tracking_name"],
            f"#{t['tracking_id']} {t['tracking_name']} {t['tracking_score']:.2f}",
            us,
            frame_id,
        )
        for t in tracks
    ]


def image_annotations(m, cam, rows: list[tuple[int, dict]]):
    """ImageAnnotations of one camera: per box that projects into it, its edges and a label."""
    us, points, texts = cam.timestamp_us, [], []
    if rows:
        boxes = boxes_of([b for _, b in rows])
        for b, corners in zip((b for _, b in rows), box_corners(boxes)):  # corners (8, 3) global
            segs = np.clip(camera_segments(corners, cam), -1e4, 1e4)  # (k, 2, 2) pixels
            if not len(segs):
                continue
            name = b["detection_name"]
            pts = [m.Point2(x=float(u), y=float(v)) for u, v in segs.reshape(-1, 2)]
            points.append(
                m.PointsAnnotation(
                    timestamp=_stamp(m, us),
                    type=m.PointsAnnotationType.LineList,
                    points=pts,
                    outline_color=_rgba(m, name),
                    thickness=2.0,
                )
            )
            top = segs.reshape(-1, 2)[np.argmin(segs.reshape(-1, 2)[:, 1])]
            texts.append(
                m.TextAnnotation(
                    timestamp=_stamp(m, us),
                    position=m.Point2(x=float(top[0]), y=float(top[1]) - 4.0),
                    text=f"{name} {b['detection_score']:.2f}",
                    font_size=14.0,
                    text_color=_rgba(m, name),
                    background_color=m.Color(r=0.0, g=0.0, b=0.0, a=0.5),
                )
            )
    return m.ImageAnnotations(timestamp=_stamp(m, us), points=points, texts=texts)


def compressed_image(m, cam):
    """The camera's image as recorded (JPEG/PNG bytes), a live array JPEG-encoded; None without one."""
    data = cam.data
    if isinstance(data, np.ndarray):
        ok, buf = cv2.imencode(".jpg", data)
        data = buf.tobytes() if ok else None
    if not isinstance(data, (bytes, bytearray)):
        return None
    fmt = "png" if bytes(data[:4]) == b"\x89PNG" else "jpeg"
    return m.CompressedImage(
        timestamp=_stamp(m, cam.timestamp_us), frame_id=cam.channel, data=bytes(data), format=fmt
    )


def camera_calibration(m, cam):
    """The camera's CameraCalibration (K, P = [K | 0], no distortion: the model reads rectified images)
    at the size of the image published with it; None when that size is unknown or is not the recorded
    one (the recorded intrinsics do not fit that image: the frame report names the camera)."""
    size = image_size_of(cam.data)
    if size is None or (cam.image_size is not None and tuple(cam.image_size) != size):
        return None
    k = np.asarray(cam.intrinsic, dtype=np.float64)  # (3, 3)
    p = np.concatenate([k, np.zeros((3, 1))], axis=1)  # (3, 4)
    return m.CameraCalibration(
        timestamp=_stamp(m, cam.timestamp_us),
        frame_id=cam.channel,
        width=size[0],
        height=size[1],
        distortion_model="",
        D=[],
        K=[float(v) for v in k.ravel()],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[float(v) for v in p.ravel()],
    )


def image_size_of(data) -> tuple[int, int] | None:
    """(w, h) of a camera record's image: a BGR array's shape, a JPEG's header, or a PNG decoded."""
    if isinstance(data, np.ndarray):
        return (int(data.shape[1]), int(data.shape[0])) if data.ndim >= 2 else None  # (h, w[, 3])
    if not isinstance(data, (bytes, bytearray)):
        return None
    size = jpeg_size(bytes(data))
    if size is None:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        size = None if img is None else (int(img.shape[1]), int(img.shape[0]))
    return size


def radar_points(frame) -> np.ndarray:
    """(n, 5) float32 x y z (global) rcs radial_velocity of every radar point the model gets."""
    from sparc.runtime.preprocess.radar import RadarPreprocessor

    if not frame.radars:
        return np.zeros((0, len(RADAR_FIELDS)), np.float32)
    pre = RadarPreprocessor(1, (-1e9, -1e9, -1e9, 1e9, 1e9, 1e9), on_error="degrade")
    feats = pre.accumulate(frame).feats  # (n, 7): x y z rcs vx_comp vy_comp dt, reference frame
    xy, v = feats[:, :2], feats[:, 4:6]
    radial = (xy * v).sum(1) / np.maximum(np.linalg.norm(xy, axis=1), 1e-6)  # (n,)
    r2g = frame.ref2global
    xyz = feats[:, :3] @ r2g[:3, :3].T + r2g[:3, 3]  # (n, 3) global
    return np.column_stack([xyz, feats[:, 3], radial]).astype(np.float32)


def point_cloud(m, us: int, points: np.ndarray, frame_id: str):
    """PointCloud of (n, 5) float32 rows in RADAR_FIELDS order."""
    f32 = m.PackedElementFieldNumericType.Float32
    fields = [m.PackedElementField(name=n, offset=4 * i, type=f32) for i, n in enumerate(RADAR_FIELDS)]
    return m.PointCloud(
        timestamp=_stamp(m, us),
        frame_id=frame_id,
        pose=_pose(m, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
        point_stride=4 * len(RADAR_FIELDS),
        fields=fields,
        data=np.ascontiguousarray(points, np.float32).tobytes(),
    )
