"""An OpenVINO graph runs in its own subnormal mode (its compile config), whatever the calling thread was
left in by what was compiled or opened after it: a later flush-on compile or an ONNX Runtime session
sets denormals-as-zero on the calling thread, where OpenVINO's CPU plugin reads an integer Where's
condition as false everywhere."""

from __future__ import annotations

import numpy as np
import pytest

from sparc.spec import GraphSpec, TensorSpec

openvino = pytest.importorskip("openvino", reason="the openvino extra is not installed")

ROWS, K = 64, 4  # an encoder-like neighbour table: (ROWS, K) indices, a row's own index where none found


def _integer_where(path):
    """Where(found [ROWS, K], neighbours int32 [ROWS, K], own int32 [ROWS, 1]) as an ONNX file, and its
    GraphSpec."""
    import onnx
    from onnx import TensorProto, helper

    io = [
        ("found", TensorProto.BOOL, "bool", (ROWS, K)),
        ("neighbours", TensorProto.INT32, "int32", (ROWS, K)),
    ]
    io += [("own", TensorProto.INT32, "int32", (ROWS, 1)), ("picked", TensorProto.INT32, "int32", (ROWS, K))]
    values = [helper.make_tensor_value_info(n, t, list(s)) for n, t, _, s in io]
    node = helper.make_node("Where", ["found", "neighbours", "own"], ["picked"])
    graph = helper.make_graph([node], "integer_where", values[:3], values[3:])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    specs = [TensorSpec(n, s, d) for n, _, d, s in io]
    return GraphSpec("radar_encoder", tuple(specs[:3]), tuple(specs[3:]))


def _feeds():
    rng = np.random.default_rng(0)
    return {
        "found": rng.random((ROWS, K)) > 0.5,
        "neighbours": rng.integers(0, ROWS, (ROWS, K)).astype(np.int32),
        "own": np.arange(ROWS, dtype=np.int32).reshape(ROWS, 1),
    }


def _flush_on_compile(core, path, spec):
    from sparc.runtime.engine.backends.openvino_graph import OvGraph

    OvGraph(core, path, "fusion_decoder", spec, "fp32", 1)  # FLUSH_DENORMAL_GRAPHS: subnormals flushed


def _ort_session(core, path, spec):
    from sparc.runtime.engine.backends.ort_sessions import create_session

    create_session(str(path))  # session.set_denormal_as_zero, as every runtime session


@pytest.mark.parametrize("opened_after", [_flush_on_compile, _ort_session], ids=["openvino", "ort"])
def test_a_graph_runs_in_its_own_subnormal_mode_whatever_was_opened_after_it(tmp_path, opened_after):
    from sparc.runtime.engine.backends.openvino_graph import OvGraph

    path = tmp_path / "where.onnx"
    spec = _integer_where(path)
    core = openvino.Core()
    graph = OvGraph(core, path, "radar_encoder", spec, "fp32", 1)  # subnormals kept
    opened_after(core, path, spec)
    feeds = _feeds()
    got = graph.run(feeds)["picked"]
    np.testing.assert_array_equal(got, np.where(feeds["found"], feeds["neighbours"], feeds["own"]))


def _bilinear_bag_sum_file(path):
    """A one-node sparc::BilinearBagSum graph (2 views of 5 x 6 maps, 2 groups) and feeds for it."""
    import onnx

    from sparc.export.op_models import bilinear_bag_sum_model

    onnx.save(bilinear_bag_sum_model(2, 5, 6, 8, 30, 2, 7, offset=3), str(path))
    rng = np.random.default_rng(0)
    return {
        "table": rng.normal(size=(63, 8)).astype(np.float32),
        "uv": rng.uniform(-0.2, 1.2, (30, 7, 2)).astype(np.float32),
        "view": rng.integers(0, 2, (30, 7)),
        "weights": rng.random((30, 2, 7)).astype(np.float32),
    }


@pytest.mark.parametrize("native", [True, False], ids=["native", "embedding-bag"])
def test_openvino_runs_bilinear_bag_sum_as_corner_rows_into_the_bag_sum(tmp_path, native):
    from sparc.runtime.engine.backends.openvino_graph import read_graph
    from sparc.runtime.engine.backends.ort_sessions import create_session

    feeds = _bilinear_bag_sum_file(tmp_path / "b.onnx")
    model = read_graph(openvino.Core(), tmp_path / "b.onnx", native=native)
    assert "GridSample" not in {o.get_type_name() for o in model.get_ops()}
    got = openvino.Core().compile_model(model, "CPU")(feeds)[0]
    want = create_session(str(tmp_path / "b.onnx")).run(None, feeds)[0]  # the GridSample body
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("native", [True, False], ids=["native", "standard-ops"])
def test_openvino_runs_neighbour_attention_as_the_kernel_or_its_standard_ops(tmp_path, native):
    import onnx

    from sparc.export.op_models import neighbour_attention_model
    from sparc.runtime.engine.backends.native import build
    from sparc.runtime.engine.backends.openvino_graph import read_graph
    from sparc.runtime.engine.backends.ort_sessions import create_session

    if native and not build().ok:
        pytest.skip(f"the native kernels cannot be built here: {build().reason}")
    onnx.save(neighbour_attention_model(9, 14, 16, 5, 4), str(tmp_path / "a.onnx"))
    rng = np.random.default_rng(0)
    feeds = {
        "q": rng.normal(size=(9, 16)).astype(np.float32),
        "keys": rng.normal(size=(14, 16)).astype(np.float32),
        "vals": rng.normal(size=(14, 16)).astype(np.float32),
        "nbr_idx": rng.integers(0, 14, (9, 5)),
        "nbr_valid": rng.random((9, 5)) < 0.7,
    }
    model = read_graph(openvino.Core(), tmp_path / "a.onnx", native=native)
    assert ("NeighbourAttention" in {o.get_type_name() for o in model.get_ops()}) == native
    # f32 hint: the CPU plugin's default on a CPU with native bf16 is bf16
    got = openvino.Core().compile_model(model, "CPU", {"INFERENCE_PRECISION_HINT": "f32"})(feeds)[0]
    want = create_session(str(tmp_path / "a.onnx")).run(None, feeds)[0]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_without_the_library_the_report_names_each_ops_fallback():
    from sparc.runtime.engine.backends.openvino_graph import NATIVE_OPS, add_sparc_ops

    core = openvino.Core()
    add_sparc_ops(core, native=False)
    assert set(core._sparc_ran) == set(NATIVE_OPS)
    assert core._sparc_ran["BilinearBagSum"].startswith("EmbeddingBagPackedSum (fallback: ")
    for op in ("NeighbourAttention", "KNN", "ColumnTopK"):
        assert core._sparc_ran[op].startswith("standard-op body (fallback: "), op
