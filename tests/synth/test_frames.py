"""Graph-input frames without a recording: names, shapes and dtypes of the graphs' specs, seeded, and a
camera ring that looks outwards."""

from __future__ import annotations

import numpy as np
import pytest

from sparc.config import reduced_config
from sparc.spec import graph_specs
from sparc.synth.frames import camera_ring, random_frame, synthetic_frames


@pytest.fixture(scope="module")
def cfg():
    return reduced_config("tiny")


def _check_against_specs(cfg, frame):
    specs = graph_specs(cfg)
    declared = {t.name: t for s in specs.values() for t in s.inputs}
    for name, arr in frame.items():
        assert arr.shape == tuple(declared[name].shape) and arr.dtype == np.dtype(declared[name].dtype), name


def test_random_frame_matches_the_graph_inputs_and_its_valid_count(cfg):
    frame = random_frame(cfg, radar_points=100)
    _check_against_specs(cfg, frame)
    assert frame["radar_valid"].sum() == 100 and frame["prev_exists"][0] == 1.0


def test_synthetic_frames_match_the_graph_inputs_and_start_a_scene(cfg):
    frames = synthetic_frames(cfg, num_frames=2)
    for frame in frames:
        _check_against_specs(cfg, frame)
    assert frames[0]["prev_exists"][0] == 0.0 and frames[1]["prev_exists"][0] == 1.0


def test_same_seed_same_frames_and_another_seed_not(cfg):
    a, b, c = (random_frame(cfg, 50, seed=s) for s in (1, 1, 2))
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["radar_points"], c["radar_points"])


def test_camera_ring_sees_a_point_ahead_of_camera_i_at_its_image_centre():
    n, h, w = 6, 256, 704
    ring = camera_ring(n, h, w)
    for i in range(n):
        yaw = 2 * np.pi * i / n
        p = ring[i].astype(np.float64) @ [10 * np.cos(yaw), 10 * np.sin(yaw), 1.5, 1.0]  # at camera height
        assert p[2] > 0
        np.testing.assert_allclose(p[:2] / p[2], [w / 2, h / 2], atol=1e-3)
