"""Camera images: each annotated box centre, projected with the devkit's own transforms, lands on pixels of
that object's colour (or of a nearer object hiding it)."""

from __future__ import annotations

import cv2
import numpy as np
from nuscenes.eval.detection.utils import category_to_detection_name
from nuscenes.utils.geometry_utils import view_points

from sparc.synth import GROUND_BGR, OBJECT_CLASSES, SKY_BGR


def faulty_files(info: dict) -> set[str]:
    """The files the faults scene broke on purpose."""
    return {f["file"] for f in info["faults"]}


def _palette() -> tuple[list[str], np.ndarray]:
    names = [*OBJECT_CLASSES, "sky", "ground"]
    colours = [c.colour for c in OBJECT_CLASSES.values()] + [SKY_BGR, GROUND_BGR]
    return names, np.array(colours, np.float64)


def test_annotated_box_centre_projects_onto_pixels_of_that_objects_colour(rec):
    """The devkit's own transforms put each box centre on its rendered object (or a nearer one)."""
    info, nusc = rec
    names, colours = _palette()
    own, checked = 0, 0
    for sample in nusc.sample:
        for channel, token in sample["data"].items():
            sd = nusc.get("sample_data", token)
            if sd["sensor_modality"] != "camera" or sd["filename"] in faulty_files(info):
                continue
            path, boxes, k = nusc.get_sample_data(token)
            img = cv2.imread(path)
            depth = {b.token: float(np.linalg.norm(b.center)) for b in boxes}
            for box in boxes:
                u, v = view_points(box.center[:, None], k, normalize=True)[:2, 0]
                if box.center[2] < 1.0 or not (2 <= u < img.shape[1] - 2 and 2 <= v < img.shape[0] - 2):
                    continue
                patch = img[int(v) - 1 : int(v) + 2, int(u) - 1 : int(u) + 2].reshape(-1, 3).mean(0)
                seen = names[int(np.argmin(np.abs(colours - patch).max(axis=1)))]
                expected = category_to_detection_name(
                    nusc.get("sample_annotation", box.token)["category_name"]
                )
                checked += 1
                if seen == expected:
                    own += 1
                    continue
                # Otherwise a nearer annotated object of the seen class must hide it.
                nearer = [
                    category_to_detection_name(box2.name)
                    for box2 in boxes
                    if depth[box2.token] < depth[box.token]
                ]
                assert seen in nearer, f"{channel}: centre of {expected} shows {seen}"
    assert checked >= 30 and own / checked > 0.85
