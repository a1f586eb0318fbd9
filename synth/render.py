"""Camera images of the generated world: sky, ground and each actor's box as a flat-coloured silhouette,
projected with the camera's real calibration (near objects occlude far ones); JPEG encoding."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sparc.synth.errors import ImageEncodeError
from sparc.synth.world import Mount, ScenePlan, box_corners, world_to_sensor

JPEG_QUALITY = 80
SKY_BGR, GROUND_BGR = (235, 206, 135), (90, 90, 90)
_FACES = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))
# Clip half-spaces in camera coordinates (n . p >= d): the near plane and a frustum (|x|, |y| <= 4 z) much
# wider than any image, which keeps pixel coordinates small enough for OpenCV.
_CLIP_N = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 4.0], [-1.0, 0.0, 4.0], [0.0, 1.0, 4.0], [0.0, -1.0, 4.0]])
_CLIP_D = np.array([0.5, 0.0, 0.0, 0.0, 0.0])


def _clip_polygon(
    poly: list[tuple[float, float, float]], planes: list[int]
) -> list[tuple[float, float, float]]:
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


def background(mount: Mount) -> np.ndarray:
    """Sky above the horizon (the row of the principal point: the cameras have no pitch), ground below,
    at the camera's image size."""
    w, h = mount.image_size
    img = np.empty((h, w, 3), np.uint8)
    horizon = int(round(mount.intrinsic[3]))
    img[:horizon] = SKY_BGR
    img[horizon:] = GROUND_BGR
    return img


def encode_jpeg(path: Path, img: np.ndarray) -> None:
    """Writes `img` (BGR) to `path` as an optimised JPEG of quality JPEG_QUALITY."""
    ok, buf = cv2.imencode(
        ".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY, cv2.IMWRITE_JPEG_OPTIMIZE, 1]
    )
    if not ok:
        raise ImageEncodeError(f"OpenCV could not encode {path} as JPEG")
    path.write_bytes(buf.tobytes())
