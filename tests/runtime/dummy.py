"""Spec-conforming stand-in graphs, frames and preprocessors for the runtime's unit tests.

The graphs have exactly the interfaces of `sparc.spec.graph_specs(cfg)` and compute simple,
deterministic functions of their inputs, so that schedule equality, memory carry-over and resets
are observable without the real model:
- camera_backbone: average pooling (stride 16 / 32) of the images and a fixed 1x1 convolution;
- radar_encoder: a fixed linear map of the points, zeroed where radar_valid is False (its int32 index
  inputs, sparc.spec.radar_index_specs, are declared and must be fed, but not used);
- fusion_decoder: scores = sigmoid(base + 0.01 * mean(features) + mean(memory) * prev_exists + 0.1 dt),
  fixed labels, boxes = fixed boxes with the score added to x; new memory = 0.5 * memory *
  prev_exists + mean(features); box_valid False for every 7th box.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from sparc.config import reduced_config
from sparc.runtime.engine.manifest_write import write_manifest
from sparc.runtime.io.errors import FrameIssue
from sparc.runtime.io.frame import Frame
from sparc.runtime.preprocess.radar_order import radar_indices
from sparc.runtime.preprocess.result import Preprocessed
from sparc.spec import graph_specs

_DT = {
    "uint8": TensorProto.UINT8,
    "bool": TensorProto.BOOL,
    "int32": TensorProto.INT32,
    "int64": TensorProto.INT64,
    "float32": TensorProto.FLOAT,
    "float16": TensorProto.FLOAT16,
}


def tiny_cfg():
    return reduced_config(
        "tiny",
        image_size=(64, 96),
        num_cams=2,
        camera_names=("CAM_FRONT", "CAM_BACK"),
        max_radar_points=1024,
        memory_len=8,
        num_propagated=4,
        num_queries=8,
        num_detections=12,
        lsa_k=4,
        sff_k=4,
    )


def _vi(t):
    return helper.make_tensor_value_info(t.name, _DT[t.dtype], list(t.shape))


def _const(name, arr):
    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(np.asarray(arr), name))


def _model(spec, nodes):
    graph = helper.make_graph(nodes, spec.name, [_vi(t) for t in spec.inputs], [_vi(t) for t in spec.outputs])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 9
    onnx.checker.check_model(model, full_check=True)
    return model


def camera_graph(spec, rng):
    c = spec.outputs[0].shape[1]
    nodes = [
        helper.make_node("Cast", ["images"], ["x"], to=TensorProto.FLOAT),
        helper.make_node("Transpose", ["x"], ["xt"], perm=[0, 3, 1, 2]),
    ]  # (N, 3, H, W)
    for out, stride in (("img_feats_s16", 16), ("img_feats_s32", 32)):
        nodes += [
            helper.make_node(
                "AveragePool", ["xt"], [f"p{stride}"], kernel_shape=[stride, stride], strides=[stride, stride]
            ),
            _const(f"w{stride}", rng.normal(size=(c, 3, 1, 1)).astype(np.float32) / 255),
            helper.make_node("Conv", [f"p{stride}", f"w{stride}"], [out]),
        ]
    return _model(spec, nodes)


def radar_graph(spec, rng):
    c = spec.outputs[0].shape[1]
    nodes = [
        _const("w", rng.normal(size=(7, c)).astype(np.float32)),
        helper.make_node("MatMul", ["radar_points", "w"], ["f"]),
        helper.make_node("Cast", ["radar_valid"], ["v"], to=TensorProto.FLOAT),
        _const("ax1", np.array([1], np.int64)),
        helper.make_node("Unsqueeze", ["v", "ax1"], ["v1"]),
        helper.make_node("Mul", ["f", "v1"], ["radar_feats"]),
    ]
    return _model(spec, nodes)


def _mean(name, out):
    return helper.make_node("ReduceMean", [name], [out], keepdims=0)


def decoder_graph(spec, cfg, rng):
    d, ncls = cfg.num_detections, cfg.num_classes
    base_boxes = np.concatenate(
        [
            rng.uniform(-30, 30, (d, 3)),
            rng.uniform(0.5, 4, (d, 3)),
            rng.uniform(-3, 3, (d, 1)),
            rng.uniform(-5, 5, (d, 2)),
        ],
        1,
    ).astype(np.float32)
    nodes = [
        _mean("img_feats_s16", "a16"),
        _mean("img_feats_s32", "a32"),
        _mean("radar_feats", "ar"),
        helper.make_node("Sum", ["a16", "a32", "ar"], ["a"]),
        _mean("mem_embed", "m0"),
        _mean("prev_exists", "pe"),
        _mean("dt", "dts"),
        helper.make_node("Mul", ["m0", "pe"], ["m"]),
        _const("base", np.linspace(2, -2, d).astype(np.float32)),
        _const("c001", np.float32(0.01)),
        _const("c01", np.float32(0.1)),
        _const("half", np.float32(0.5)),
        helper.make_node("Mul", ["a", "c001"], ["a1"]),
        helper.make_node("Mul", ["dts", "c01"], ["t1"]),
        helper.make_node("Sum", ["base", "a1", "m", "t1"], ["logit"]),
        helper.make_node("Sigmoid", ["logit"], ["scores"]),
        _const("labels", (np.arange(d) % ncls).astype(np.int64)),
        _const("bb", base_boxes),
        _const("xmask", np.eye(9, dtype=np.float32)[0]),
        _const("ax1", np.array([1], np.int64)),
        helper.make_node("Unsqueeze", ["scores", "ax1"], ["s1"]),
        helper.make_node("Mul", ["s1", "xmask"], ["sx"]),
        helper.make_node("Add", ["bb", "sx"], ["boxes"]),
        _const("box_valid", np.arange(d) % 7 != 6),
        _const("views_dropped", np.zeros(1, np.int64)),
    ]
    for name in ("mem_embed", "mem_ref", "mem_vel", "mem_age", "mem_pose"):
        nodes += [
            helper.make_node("Mul", [name, "pe"], [f"{name}_p"]),
            helper.make_node("Mul", [f"{name}_p", "half"], [f"{name}_h"]),
            helper.make_node("Add", [f"{name}_h", "a"], [f"new_{name}"]),
        ]
    return _model(spec, nodes)


def write_dummy_export(out_dir: Path, cfg=None, seed: int = 0) -> Path:
    """Writes the three stand-in graphs (fp32) and a manifest; returns the export directory."""
    cfg = cfg or tiny_cfg()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    specs = graph_specs(cfg, "fp32")
    models = {
        "camera_backbone": camera_graph(specs["camera_backbone"], rng),
        "radar_encoder": radar_graph(specs["radar_encoder"], rng),
        "fusion_decoder": decoder_graph(specs["fusion_decoder"], cfg, rng),
    }
    files = {}
    for name, model in models.items():
        onnx.save(model, out_dir / f"{name}.fp32.onnx")
        files[name] = f"{name}.fp32.onnx"
    write_manifest(out_dir, cfg=cfg, graph_files={"fp32": files}, ops_mode="standard")
    return out_dir


def make_frames(
    scene: str,
    n: int,
    start_us: int = 1_000_000,
    step_us: int = 500_000,
    yaw_rate: float = 0.05,
    speed: float = 5.0,
) -> list[Frame]:
    """n keyframes of a scene driving on a gentle curve far from the origin (global poses in metres)."""
    frames = []
    for i in range(n):
        t = i * step_us * 1e-6
        yaw = yaw_rate * t
        pose = np.eye(4)
        pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        pose[:3, 3] = [1800.0 + speed * t, 900.0 + 0.3 * speed * t, 0.5]
        frames.append(
            Frame(
                scene_name=scene,
                scene_token=f"tok-{scene}",
                sample_token=f"{scene}-{i:03d}",
                index_in_scene=i,
                scene_start=i == 0,
                timestamp_us=start_us + i * step_us,
                ego2global=pose,
                ref2ego=np.eye(4),
            )
        )
    return frames


class DummyCamera:
    """Frame -> images (pixels seeded by the sample token) + a fixed ego2img; `broken` tokens raise."""

    def __init__(self, cfg, broken: set[str] | None = None):
        self.cfg, self.broken = cfg, broken or set()

    def __call__(self, frame):
        if frame.sample_token in self.broken:
            raise ValueError(f"camera image of {frame.sample_token} is corrupt")
        h, w = self.cfg.image_size
        seed = sum(frame.sample_token.encode())
        images = np.random.default_rng(seed).integers(0, 256, (self.cfg.num_cams, h, w, 3), dtype=np.uint8)
        return Preprocessed(
            {"images": images, "ego2img": np.tile(np.eye(4, dtype=np.float32), (self.cfg.num_cams, 1, 1))}
        )


class DummyRadar:
    """Frame -> radar points seeded by the sample token; `degraded` tokens report an issue, `nan`
    tokens get a NaN point (as if a preprocessing bug let one through)."""

    def __init__(self, cfg, degraded: set[str] | None = None, nan: set[str] | None = None):
        self.cfg, self.degraded, self.nan = cfg, degraded or set(), nan or set()

    def __call__(self, frame):
        p = self.cfg.max_radar_points
        rng = np.random.default_rng(sum(frame.sample_token.encode()) + 7)
        pts = rng.normal(size=(p, 7)).astype(np.float32)
        valid = np.arange(p) < p // 2
        pts[~valid] = 0
        if frame.sample_token in self.nan:
            pts[0, 0] = np.nan
        issues = (
            [
                FrameIssue(
                    "radar_nan", "RADAR_FRONT", None, f"NaN rows in {frame.sample_token}", "rows dropped"
                )
            ]
            if frame.sample_token in self.degraded
            else []
        )
        indices = radar_indices(self.cfg, np.nan_to_num(pts), valid)  # as RadarPreprocessor feeds them
        return Preprocessed({"radar_points": pts, "radar_valid": valid, **indices}, issues)


def report_views_dropped(monkeypatch, counts) -> None:
    """Makes every OrtBackend's decoder report views_dropped = counts[i] for its i-th frame (the stand-in
    decoder always reports 0), as a model with a too small max_views_per_point would on an overlapping rig."""
    from sparc.runtime.engine.backends.ort import OrtBackend
    from sparc.spec import VIEWS_DROPPED

    real, it = OrtBackend.run, iter(counts)

    def run(self, graph, feeds):
        outs = real(self, graph, feeds)
        if graph == "fusion_decoder":
            outs[VIEWS_DROPPED] = np.array([next(it)], np.int64)
        return outs

    monkeypatch.setattr(OrtBackend, "run", run)
