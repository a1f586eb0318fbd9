"""The OpenVINO load-time check: outputs compared column by column (a wrong column is named, rounding and
reordered top-k rows pass), the verdict cache (keyed, overridable, never an error), and the ten-node
atan2 pattern of the torch exporter, compiled by OpenVINO on whatever CPU runs the suite: the check flags
it exactly when OpenVINO gets it wrong there."""

from __future__ import annotations

import numpy as np
import pytest

from sparc.runtime.engine.backends.openvino_check import (
    CACHE_ENV,
    INPUT_PREFIX,
    OUTPUT_PREFIX,
    Verdict,
    VerdictCache,
    cache_path,
    compare,
    cpu_id,
    run_check,
)


def _outputs(seed=0, d=40, m=24, c=16):
    """Decoder-like outputs: a detection group, a memory group and a feature map."""
    rng = np.random.default_rng(seed)
    scores = np.sort(rng.random(d).astype(np.float32))[::-1].copy()
    boxes = rng.normal(0, 10, (d, 9)).astype(np.float32)
    boxes[:, 6] = rng.uniform(-np.pi, np.pi, d)
    return {
        "scores": scores,
        "labels": rng.integers(0, 10, d).astype(np.int64),
        "boxes": boxes,
        "box_valid": rng.random(d) > 0.2,
        "new_mem_ref": rng.normal(0, 10, (m, 3)).astype(np.float32),
        "new_mem_embed": rng.normal(0, 1, (m, c)).astype(np.float32),
        "img_feats_s16": rng.normal(0, 5, (2, c, 6, 8)).astype(np.float32),
        "views_dropped": np.array([3], np.int64),
    }


def test_a_wrong_yaw_column_is_named_while_the_other_columns_pass():
    ref = _outputs()
    test = {k: v.copy() for k, v in ref.items()}
    test["boxes"][:, 6] = 0.0  # what OpenVINO's snippets gave on AVX2
    bad = compare(ref, test, "fp32")
    assert len(bad) == 1 and bad[0].startswith("boxes[:, 6]:"), bad


def test_rounding_within_the_tolerance_passes():
    ref = _outputs()
    rng = np.random.default_rng(1)
    test = {
        k: (v + rng.normal(0, 1e-5, v.shape).astype(v.dtype)) if v.dtype.kind == "f" else v
        for k, v in ref.items()
    }
    assert compare(ref, test, "fp32") == []


def test_reordered_detection_rows_are_matched_before_comparing():
    ref = _outputs()
    perm = np.arange(len(ref["scores"]))
    perm[[3, 4]] = perm[[4, 3]]
    perm[[10, 11, 12]] = perm[[12, 10, 11]]
    test = dict(ref, **{n: ref[n][perm] for n in ("scores", "labels", "boxes", "box_valid")})
    assert compare(ref, test, "bf16") == []  # 5 of 40 rows moved: over bf16's 10% without the matching


def test_a_wrong_channel_of_a_feature_map_is_named():
    ref = _outputs()
    test = dict(ref, img_feats_s16=ref["img_feats_s16"].copy())
    test["img_feats_s16"][:, 5] *= 1.5
    bad = compare(ref, test, "fp32")
    assert [b.split(":")[0] for b in bad] == ["img_feats_s16 column 5"]


def test_non_finite_values_never_agree():
    ref = _outputs()
    test = dict(ref, new_mem_embed=np.full_like(ref["new_mem_embed"], np.nan))
    assert len(compare(ref, test, "fp32")) == ref["new_mem_embed"].shape[1]


def test_report_counters_are_not_compared():
    ref = _outputs()
    assert compare(ref, dict(ref, views_dropped=np.array([4], np.int64)), "fp32") == []


def test_cache_round_trip_and_env_override(tmp_path, monkeypatch):
    path = tmp_path / "sub" / "verdicts.json"
    monkeypatch.setenv(CACHE_ENV, str(path))
    assert cache_path() == path
    key = VerdictCache.key(cpu_id(), "2026.5.1", "a" * 64, "fp32", "b" * 64)
    VerdictCache().put(key, Verdict(False, "boxes[:, 6]: 0.0% of rows agree"))
    got = VerdictCache().get(key)
    assert got == Verdict(False, "boxes[:, 6]: 0.0% of rows agree", cached=True)
    assert VerdictCache().get(VerdictCache.key(cpu_id(), "2026.6.0", "a" * 64, "fp32", "b" * 64)) is None


def test_cpu_id_names_the_isa_flags():
    assert "[isa " in cpu_id()


# --- the torch exporter's atan2, compiled by OpenVINO on this CPU ------------------------------------
def _exporter_atan2(n: int):
    """The ten nodes the torch exporter writes for torch.atan2(y, x) (opset 18)."""
    from onnx import TensorProto, helper, numpy_helper

    node = helper.make_node
    nodes = [
        node("Div", ["y", "x"], ["q"]),
        node("Atan", ["q"], ["a"]),
        node("Greater", ["y", "zero"], ["y_pos"]),
        node("Add", ["a", "pi"], ["a_plus"]),
        node("Sub", ["a", "pi"], ["a_minus"]),
        node("Where", ["y_pos", "a_plus", "a_minus"], ["shifted"]),
        node("Less", ["x", "zero"], ["x_neg"]),
        node("Where", ["x_neg", "shifted", "a"], ["r"]),
        node("IsNaN", ["r"], ["nan"]),
        node("Where", ["nan", "zero", "r"], ["yaw"]),
    ]
    io = [helper.make_tensor_value_info(k, TensorProto.FLOAT, [n, 1]) for k in ("y", "x", "yaw")]
    consts = [
        numpy_helper.from_array(np.array(0.0, np.float32), "zero"),
        numpy_helper.from_array(np.array(np.pi, np.float32), "pi"),
    ]
    graph = helper.make_graph(nodes, "exporter_atan2", io[:2], io[2:], consts)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_the_check_flags_the_exporter_atan2_exactly_when_openvino_gets_it_wrong(tmp_path, precision):
    ov = pytest.importorskip("openvino", reason="the openvino extra is not installed")
    from sparc.runtime.engine.backends.openvino_graph import compile_config

    n = 300
    rng = np.random.default_rng(0)
    y, x = (rng.standard_normal((n, 1)).astype(np.float32) for _ in range(2))
    truth = np.arctan2(y, x)  # no zeros: the pattern is atan2 there
    check = tmp_path / "check.npz"
    np.savez(check, **{f"{INPUT_PREFIX}y": y, f"{INPUT_PREFIX}x": x, f"{OUTPUT_PREFIX}yaw": truth})
    core = ov.Core()
    compiled = core.compile_model(
        core.read_model(_exporter_atan2(n).SerializeToString()), "CPU", compile_config(precision, 2)
    )
    got = {}

    def run(feeds):
        got["yaw"] = compiled(feeds)[compiled.outputs[0]]
        return dict(got)

    verdict = run_check(run, check, precision)
    # right: arctan2 to rounding (1e-7 in f32, ~1e-2 where the bf16 hint is real bf16); wrong: 0 (3 rad off)
    openvino_right = np.abs(got["yaw"] - truth).max() <= {"fp32": 1e-3, "bf16": 0.05}[precision]
    assert verdict.passed == openvino_right, (verdict, float(np.abs(got["yaw"] - truth).max()))
    if not openvino_right:
        assert verdict.reason.startswith("yaw[:, 0]:")
