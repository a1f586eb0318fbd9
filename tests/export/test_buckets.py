"""Radar shape buckets at export: bucket graphs equal the full-size graphs on the valid points."""

import numpy as np
import onnx
import pytest
import torch
from onnx import TensorProto, helper

from sparc.config import reduced_config
from sparc.export.buckets import (
    bucket_chains,
    cut_radar,
    export_fp32_buckets,
    mapped_keep,
    validate_buckets,
)
from sparc.export.cli import parser
from sparc.export.graphs import export_graph
from sparc.export.validate import compare_chains, ort_runner, run_chain
from sparc.model import build_model
from sparc.reference import TorchReference
from sparc.spec import BUCKET_GRAPHS, graph_specs
from sparc.synth.frames import synthetic_frames

torch.set_num_threads(2)
BUCKET = 64


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A one-layer reduced tiny at 128 radar slots: its full-size pair and bucket 64 (fp32), frames and
    the torch chain over them."""
    torch.manual_seed(0)
    model = build_model(reduced_config("tiny", num_decoder_layers=1, max_radar_points=128))
    cfg, tmp = model.cfg, tmp_path_factory.mktemp("buckets")
    specs = graph_specs(cfg)
    for g in BUCKET_GRAPHS:
        (tmp / "fp32").mkdir(exist_ok=True)
        onnx.save(export_graph(model.stage(g), specs[g]), str(tmp / "fp32" / f"{g}.onnx"))
    export_fp32_buckets(model, (BUCKET,), "custom", 18, tmp, log=lambda _: None)
    frames = synthetic_frames(cfg, 2)
    chain32 = run_chain(TorchReference(model).run_graph, cfg, "fp32", frames)
    return cfg, tmp, frames, chain32


def test_bucket_graphs_equal_the_full_size_graphs_on_the_valid_points(exported):
    cfg, tmp, frames, chain32 = exported
    record, checks = validate_buckets(cfg, tmp, {"fp32": (BUCKET,)}, frames, "synthetic", chain32, log=print)
    assert record["passed"] and record["buckets"]["fp32"]["64"]["passed"]
    assert {c.graph for c in checks} == set(BUCKET_GRAPHS)
    assert all(c.passed for c in checks if c.gating)
    feats = next(c for c in checks if c.output == "radar_feats")
    assert feats.max_abs <= 1e-4  # the same-input FP32 tolerance on features


def test_bucket_validation_fails_a_bucket_whose_outputs_differ(exported):
    cfg, tmp, frames, chain32 = exported
    full = ort_runner({g: str(tmp / "fp32" / f"{g}.onnx") for g in BUCKET_GRAPHS})
    bucket = ort_runner({g: str(tmp / "fp32" / f"p{BUCKET}" / f"{g}.onnx") for g in BUCKET_GRAPHS})

    def off(graph, feeds):  # a bucket whose radar features are 1% off
        outs = bucket(graph, feeds)
        return {**outs, "radar_feats": outs["radar_feats"] * 1.01} if graph == "radar_encoder" else outs

    ref, test = bucket_chains(cfg, "fp32", (full, off), BUCKET, frames, chain32)
    checks = compare_chains(cfg, ref, test, "fp32", "perturbed bucket")
    assert not next(c for c in checks if c.output == "radar_feats").passed


def test_validation_frames_feed_the_same_valid_points_at_both_sizes(exported):
    cfg, _, frames, _ = exported
    full, bucket = cut_radar(frames[0], cfg, BUCKET, keep=40)
    assert full["radar_points"].shape == (128, 7) and bucket["radar_points"].shape == (BUCKET, 7)
    assert full["radar_valid"].sum() == bucket["radar_valid"].sum() == 40
    np.testing.assert_array_equal(full["radar_points"][:BUCKET], bucket["radar_points"])
    assert bucket["radar_perm"].shape[-1] == BUCKET


def _chain(names, ops):
    nodes = [
        helper.make_node(op, [f"x{i}"], [f"x{i + 1}"], name=n) for i, (n, op) in enumerate(zip(names, ops))
    ]
    vi = [helper.make_tensor_value_info(n, TensorProto.FLOAT, [2]) for n in ("x0", f"x{len(ops)}")]
    return helper.make_model(helper.make_graph(nodes, "g", vi[:1], vi[1:]))


def test_fp16_buckets_keep_the_full_size_fp32_nodes_by_position():
    full = _chain(["a_1", "b_2", "c_3"], ["Relu", "Exp", "Sigmoid"])
    bucket = _chain(["a_7", "b_8", "c_9"], ["Relu", "Exp", "Sigmoid"])
    assert mapped_keep(full, bucket, {"b_2"}) == {"b_8"}


def test_fp16_buckets_align_past_a_node_folded_at_one_size_and_keep_unaligned_nodes_fp32():
    ops = ["Relu", "Exp", "Sigmoid", "Tanh"] * 15  # 60 nodes: one unaligned node is under 2%
    full = _chain([f"f{i}" for i in range(60)], ops)
    bucket = _chain([f"b{i}" for i in range(59)], ops[:10] + ops[11:])  # node 10 folded away
    assert mapped_keep(full, bucket, {"f5", "f10", "f20"}) == {"b5", "b19"}
    extra = _chain([f"b{i}" for i in range(61)], ops[:10] + ["Abs"] + ops[10:])  # one node more
    assert mapped_keep(full, extra, {"f20"}) == {"b21", "b10"}


def test_fp16_buckets_are_refused_when_the_graphs_do_not_line_up():
    full = _chain(["a_1", "b_2", "c_3"], ["Relu", "Exp", "Sigmoid"])
    assert mapped_keep(full, _chain(["a", "b", "c"], ["Relu", "Sigmoid", "Exp"]), {"b_2"}) is None


@pytest.mark.parametrize(
    ("argv", "want"),
    [([], None), (["--radar-buckets", "256", "512"], [256, 512]), (["--radar-buckets"], [])],
)
def test_sparc_export_radar_buckets_flag(argv, want):
    assert parser().parse_args(["ck.pt", "-o", "out", *argv]).radar_buckets == want
