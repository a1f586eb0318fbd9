"""The native OpenVINO NeighbourAttention kernel equals the op's ONNX function body (run by ONNX Runtime)
on random inputs (invalid neighbours, a query without any, any head width), takes int32 indices, never
reads an invalid neighbour's rows, rejects an index outside the tables, and equals the body on every
decoder layer's own inputs of a stored frame. Skipped with the reason when this machine cannot build
the kernel."""

from __future__ import annotations

import numpy as np
import pytest

from tests.runtime.engine.backends.native_cases import node_inputs, run_body

openvino = pytest.importorskip("openvino", reason="the openvino extra is not installed")
onnxruntime = pytest.importorskip("onnxruntime")

QUERIES, ROWS, CHANNELS, NEIGHBOURS, HEADS = 11, 23, 64, 6, 2  # dh = 32: a specialised width


def _graph(queries=QUERIES, rows=ROWS, channels=CHANNELS, neighbours=NEIGHBOURS, heads=HEADS):
    from sparc.export.op_models import neighbour_attention_model

    return neighbour_attention_model(queries, rows, channels, neighbours, heads)


def _native(native_library, model):
    """The model compiled by OpenVINO with the extension: the node is the library's operation."""
    core = openvino.Core()
    core.add_extension(str(native_library))
    ov_model = core.read_model(model.SerializeToString())
    assert "NeighbourAttention" in {op.get_type_name() for op in ov_model.get_ops()}
    return core.compile_model(ov_model, "CPU", {"INFERENCE_NUM_THREADS": 2})


def _feeds(rng, queries=QUERIES, rows=ROWS, channels=CHANNELS, neighbours=NEIGHBOURS):
    valid = rng.random((queries, neighbours)) < 0.7
    valid[0] = False  # a query without a valid neighbour
    return {
        "q": rng.normal(size=(queries, channels)).astype(np.float32),
        "keys": rng.normal(size=(rows, channels)).astype(np.float32),
        "vals": rng.normal(size=(rows, channels)).astype(np.float32),
        "nbr_idx": rng.integers(0, rows, (queries, neighbours)),
        "nbr_valid": valid,
    }


def test_kernel_equals_the_onnx_body_on_random_inputs(native_library):
    model, feeds = _graph(), _feeds(np.random.default_rng(0))
    got = _native(native_library, model)(feeds)[0]
    np.testing.assert_allclose(got, run_body(model, feeds), rtol=1e-5, atol=1e-6)
    assert not got[0].any()  # no valid neighbour: 0


def test_kernel_equals_the_onnx_body_for_any_head_width(native_library):
    model = _graph(channels=60, heads=5)  # dh = 12: the generic width
    feeds = _feeds(np.random.default_rng(1), channels=60)
    np.testing.assert_allclose(
        _native(native_library, model)(feeds)[0], run_body(model, feeds), rtol=1e-5, atol=1e-6
    )


def test_int32_indices_give_the_int64_result(native_library):
    from onnx import TensorProto

    model, feeds = _graph(), _feeds(np.random.default_rng(2))
    want = _native(native_library, model)(feeds)[0]
    narrow = _graph()
    narrow.graph.input[3].type.tensor_type.elem_type = TensorProto.INT32
    got = _native(native_library, narrow)({**feeds, "nbr_idx": feeds["nbr_idx"].astype(np.int32)})[0]
    np.testing.assert_array_equal(got, want)


def test_an_invalid_neighbours_rows_are_never_read(native_library):
    feeds = _feeds(np.random.default_rng(3))
    feeds["nbr_idx"][~feeds["nbr_valid"]] = ROWS - 1  # every invalid neighbour points at the last row
    feeds["nbr_idx"][feeds["nbr_valid"]] %= ROWS - 1  # no valid one does
    feeds["keys"][ROWS - 1] = np.nan
    feeds["vals"][ROWS - 1] = np.nan
    assert np.isfinite(_native(native_library, _graph())(feeds)[0]).all()


def test_an_index_outside_the_tables_raises_naming_it(native_library):
    feeds = _feeds(np.random.default_rng(4))
    feeds["nbr_idx"][3, 2] = ROWS
    with pytest.raises(RuntimeError, match=r"nbr_idx\[3, 2\] = 23 is outside the tables' 23 rows"):
        _native(native_library, _graph())(feeds)


def test_kernel_equals_the_onnx_body_on_a_stored_frames_decoder_inputs(native_library, tiny_export):
    import onnx
    from onnx import TensorProto

    from sparc.runtime.engine.manifest import Manifest

    manifest = Manifest.load(tiny_export)
    types = (TensorProto.FLOAT,) * 3 + (TensorProto.INT64, TensorProto.BOOL)
    decoder = onnx.load(str(manifest.graph_path("fusion_decoder", "fp32")))
    nodes = node_inputs(decoder, manifest.check_data("fusion_decoder")[0], "NeighbourAttention", types)
    assert nodes, "the decoder has no NeighbourAttention node: export with --ops custom"
    for attrs, values in nodes:
        feeds, heads = dict(zip(("q", "keys", "vals", "nbr_idx", "nbr_valid"), values)), attrs["heads"]
        (q, c), (r, _), k = feeds["q"].shape, feeds["keys"].shape, feeds["nbr_idx"].shape[1]
        model = _graph(q, r, c, k, heads)
        np.testing.assert_allclose(
            _native(native_library, model)(feeds)[0], run_body(model, feeds), rtol=1e-4, atol=1e-5
        )
