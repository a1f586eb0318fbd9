"""The sparc ONNX domain: one node per op, a model-local fallback, identical results in every runtime."""

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from onnx.reference import ReferenceEvaluator

import sparc.ops as sops
from sparc.export import ops as xo
from sparc.export.graphs import export_graph
from sparc.ops.custom import current_mode, custom_ops_enabled
from sparc.spec import GraphSpec, TensorSpec

torch.set_num_threads(2)


class AllOps(torch.nn.Module):
    """Every sparc op once, as the model uses them (kNN on points, SFF columns, decoding top-k,
    perspective sampling: the second level of a 2-camera table, 3 x 4 maps after 2 rows of level 0;
    4-head attention over the kNN neighbours' rows)."""

    def forward(
        self,
        q,
        keys,
        valid,
        u,
        u_valid,
        centres,
        scores,
        table,
        rows_idx,
        bag_w,
        maps,
        uv,
        view,
        uv_w,
        att_q,
        att_keys,
        att_vals,
    ):
        idx, nbr_valid = sops.knn(q, keys, valid, 6)
        col_idx, col_valid = sops.column_topk(u, u_valid, centres, 4)
        top, top_idx, rows = sops.topk_gather(scores, table, 5, row_divisor=3)
        bags = sops.grouped_bag_sum(table, rows_idx, bag_w)
        sampled = sops.bilinear_bag_sum(maps, uv, view, uv_w, 2, 3, 4, 2)
        attended = sops.neighbour_attention(att_q, att_keys, att_vals, idx, nbr_valid, 4)
        return idx, nbr_valid, col_idx, col_valid, top, top_idx, rows, bags, sampled, attended


SPEC = GraphSpec(
    "all_ops",
    inputs=(
        TensorSpec("q", (20, 3), "float32"),
        TensorSpec("keys", (40, 3), "float32"),
        TensorSpec("valid", (40,), "bool"),
        TensorSpec("u", (2, 30), "float32"),
        TensorSpec("u_valid", (2, 30), "bool"),
        TensorSpec("centres", (8,), "float32"),
        TensorSpec("scores", (36,), "float32"),
        TensorSpec("table", (12, 4), "float32"),
        TensorSpec("rows_idx", (6, 10), "int64"),
        TensorSpec("bag_w", (6, 2, 10), "float32"),
        TensorSpec("maps", (26, 4), "float32"),
        TensorSpec("uv", (6, 7, 2), "float32"),
        TensorSpec("view", (6, 7), "int64"),
        TensorSpec("uv_w", (6, 2, 7), "float32"),
        TensorSpec("att_q", (20, 16), "float32"),
        TensorSpec("att_keys", (40, 16), "float32"),
        TensorSpec("att_vals", (40, 16), "float32"),
    ),
    outputs=(
        TensorSpec("idx", (20, 6), "int64"),
        TensorSpec("nbr_valid", (20, 6), "bool"),
        TensorSpec("col_idx", (2, 8, 4), "int64"),
        TensorSpec("col_valid", (2, 8, 4), "bool"),
        TensorSpec("top", (5,), "float32"),
        TensorSpec("top_idx", (5,), "int64"),
        TensorSpec("rows", (5, 4), "float32"),
        TensorSpec("bags", (6, 4), "float32"),
        TensorSpec("sampled", (6, 4), "float32"),
        TensorSpec("attended", (20, 16), "float32"),
    ),
)


def _arrays(seed=0):
    rng = np.random.default_rng(seed)
    valid = rng.random(40) < 0.7
    valid[:8] = True
    u_valid = rng.random((2, 30)) < 0.5
    u_valid[1] = False  # a view without any valid point: every slot invalid
    u_valid[1, :2] = True
    return {
        "q": rng.normal(size=(20, 3)).astype(np.float32),
        "keys": rng.normal(size=(40, 3)).astype(np.float32),
        "valid": valid,
        "u": rng.uniform(0, 8, (2, 30)).astype(np.float32),
        "u_valid": u_valid,
        "centres": np.arange(8, dtype=np.float32) + 0.5,
        "scores": rng.random(36).astype(np.float32),
        "table": rng.normal(size=(12, 4)).astype(np.float32),
        "rows_idx": rng.integers(0, 12, (6, 10)),
        "bag_w": rng.random((6, 2, 10)).astype(np.float32),
        "maps": rng.normal(size=(26, 4)).astype(np.float32),
        "uv": rng.uniform(-0.2, 1.2, (6, 7, 2)).astype(np.float32),  # some corners off the map
        "view": rng.integers(0, 2, (6, 7)),
        "uv_w": rng.random((6, 2, 7)).astype(np.float32),
        "att_q": rng.normal(size=(20, 16)).astype(np.float32),
        "att_keys": rng.normal(size=(40, 16)).astype(np.float32),
        "att_vals": rng.normal(size=(40, 16)).astype(np.float32),
    }


@pytest.fixture(scope="module")
def custom_model():
    return export_graph(AllOps(), SPEC, ops_mode="custom")


def _ort(model):
    return ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])


def _reference_outputs(arrays):
    with torch.no_grad():
        return [o.numpy() for o in AllOps()(*(torch.from_numpy(arrays[t.name]) for t in SPEC.inputs))]


def _assert_same_semantics(got, want):
    """Indices only where the reference says the slot is valid (invalid slots point anywhere)."""
    idx, nv, cidx, cv, top, tidx, rows, bags, sampled, attended = want
    g_idx, g_nv, g_cidx, g_cv, g_top, g_tidx, g_rows, g_bags, g_sampled, g_attended = got
    np.testing.assert_array_equal(g_nv, nv)
    np.testing.assert_array_equal(g_idx[nv], idx[nv])
    np.testing.assert_array_equal(g_cv, cv)
    np.testing.assert_array_equal(g_cidx[cv], cidx[cv])
    np.testing.assert_array_equal(g_tidx, tidx)
    np.testing.assert_allclose(g_top, top, rtol=0, atol=0)
    np.testing.assert_allclose(g_rows, rows, rtol=0, atol=0)
    np.testing.assert_allclose(g_bags, bags, rtol=1e-5, atol=1e-5)  # sums in another order
    np.testing.assert_allclose(g_sampled, sampled, rtol=1e-5, atol=1e-5)  # GridSample vs corner rows
    np.testing.assert_allclose(g_attended, attended, rtol=1e-5, atol=1e-5)


def test_custom_mode_emits_one_sparc_node_per_op_with_a_local_function(custom_model):
    sparc_nodes = [n.op_type for n in custom_model.graph.node if n.domain == xo.DOMAIN]
    assert sorted(sparc_nodes) == [
        "BilinearBagSum",
        "ColumnTopK",
        "GroupedBagSum",
        "KNN",
        "NeighbourAttention",
        "TopKGather",
    ]
    assert {(f.domain, f.name) for f in custom_model.functions} == {(xo.DOMAIN, n) for n in xo.OP_NAMES}
    attrs = {
        n.op_type: {a.name: a.i for a in n.attribute} for n in custom_model.graph.node if n.domain == "sparc"
    }
    assert attrs["KNN"] == {"k": 6} and attrs["TopKGather"] == {"k": 5, "row_divisor": 3}
    assert attrs["BilinearBagSum"] == {"offset": 2, "height": 3, "width": 4, "cams": 2}
    assert attrs["NeighbourAttention"] == {"heads": 4}


def test_custom_graph_runs_on_onnxruntime_without_a_kernel(custom_model):
    arrays = _arrays()
    _assert_same_semantics(_ort(custom_model).run(None, arrays), _reference_outputs(arrays))


def _tied_arrays(seed=0):
    """`_arrays` with values on coarse grids: exact ties among the selected and at the k-th place."""
    a = _arrays(seed)
    rng = np.random.default_rng(seed)
    a["q"] = rng.integers(0, 3, (20, 3)).astype(np.float32) + 0.5  # 8 grid keys at equal distance
    a["keys"] = rng.integers(0, 4, (40, 3)).astype(np.float32)
    a["u"] = rng.integers(0, 9, (2, 30)).astype(np.float32)  # 0.5 px either side of a column centre
    a["scores"] = rng.integers(0, 4, 36).astype(np.float32) / 4
    return a


def test_ties_select_the_same_entries_on_onnxruntime_as_the_reference(custom_model):
    for seed in range(3):
        arrays = _tied_arrays(seed)
        _assert_same_semantics(_ort(custom_model).run(None, arrays), _reference_outputs(arrays))


def test_standard_mode_has_only_standard_domains(custom_model):
    std = xo.inline_sparc(custom_model)
    assert xo.domains(std) <= {"", "ai.onnx"}
    assert all(o.domain in ("", "ai.onnx") for o in std.opset_import)
    onnx.checker.check_model(std, full_check=True)


def test_custom_and_standard_modes_give_identical_outputs(custom_model):
    std = export_graph(AllOps(), SPEC, ops_mode="standard")
    assert xo.domains(std) <= {"", "ai.onnx"}
    for seed in range(3):
        arrays = _arrays(seed)
        for a, b in zip(_ort(custom_model).run(None, arrays), _ort(std).run(None, arrays)):
            np.testing.assert_array_equal(a, b)


def test_reference_evaluator_matches_torch_reference(custom_model):
    arrays = _arrays(1)
    got = ReferenceEvaluator(xo.inline_sparc(custom_model)).run(None, arrays)
    _assert_same_semantics(got, _reference_outputs(arrays))


def test_fp16_inputs_run_through_the_function_bodies():
    """The bodies are type-polymorphic like the reference: FP16 scores and table stay FP16."""
    spec = GraphSpec(
        "tg",
        inputs=(TensorSpec("scores", (36,), "float32"), TensorSpec("table", (12, 4), "float32")),
        outputs=(
            TensorSpec("top", (5,), "float32"),
            TensorSpec("top_idx", (5,), "int64"),
            TensorSpec("rows", (5, 4), "float32"),
        ),
    )

    class TG(torch.nn.Module):
        def forward(self, s, t):
            return sops.topk_gather(s, t, 5, 3)

    m = export_graph(TG(), spec)
    for t in (*m.graph.input, *m.graph.output):
        if t.type.tensor_type.elem_type == onnx.TensorProto.FLOAT:
            t.type.tensor_type.elem_type = onnx.TensorProto.FLOAT16
    a = _arrays()
    out = _ort(m).run(
        None, {"scores": a["scores"].astype(np.float16), "table": a["table"].astype(np.float16)}
    )
    want = torch.topk(torch.from_numpy(a["scores"].astype(np.float16)), 5)
    assert out[0].dtype == np.float16 and out[2].dtype == np.float16
    np.testing.assert_array_equal(out[1], want.indices.numpy())


def test_mode_switch_routes_to_torch_custom_ops_and_restores():
    a = {k: torch.from_numpy(v) for k, v in _arrays().items()}
    ref = sops.knn(a["q"], a["keys"], a["valid"], 6)
    with custom_ops_enabled():
        assert current_mode() == "custom"
        graph = torch.fx.experimental.proxy_tensor.make_fx(lambda q, k, v: sops.knn(q, k, v, 6))(
            a["q"], a["keys"], a["valid"]
        )
        eager = sops.knn(a["q"], a["keys"], a["valid"], 6)
    assert current_mode() == "reference"
    assert any("sparc.knn" in str(n.target) for n in graph.graph.nodes)
    for x, y in zip(ref, eager):
        assert torch.equal(x, y)
