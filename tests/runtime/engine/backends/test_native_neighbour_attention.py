"""The native OpenVINO NeighbourAttention kernel equals the op's ONNX function body (run by ONNX Runtime)
on random inputs (invalid neighbours, a query without any, any head width), takes int32 indices, never
reads an invalid neighbour's rows, rejects an index outside the tables, and equals the body on every
decoder layer's own inputs of a stored frame. Skipped with the reason when this machine cannot build
the kernel."""

from __future__ import annotations

import numpy as np
import pytest

from sparc.runtime.engine.backends.native import build

openvino = pytest.importorskip("openvino", reason="the openvino extra is not installed")
onnxruntime = pytest.importorskip("onnxruntime")

QUERIES, ROWS, CHANNELS, NEIGHBOURS, HEADS = 11, 23, 64, 6, 2  # dh = 32: a specialised width


@pytest.fixture(scope="module")
def library():
    """The extension library of this machine (built once into the per-user cache, then reused)."""
    status = build()
    if not status.ok:
        pytest.skip(f"the native kernels cannot be built here: {status.reason}")
    return status.library


def _graph(queries=QUERIES, rows=ROWS, channels=CHANNELS, neighbours=NEIGHBOURS, heads=HEADS):
    from sparc.export.op_models import neighbour_attention_model

    return neighbour_attention_model(queries, rows, channels, neighbours, heads)


def _native(library, model):
    """The model compiled by OpenVINO with the extension: the node is the library's operation."""
    core = openvino.Core()
    core.add_extension(str(library))
    ov_model = core.read_model(model.SerializeToString())
    assert "NeighbourAttention" in {op.get_type_name() for op in ov_model.get_ops()}
    return core.compile_model(ov_model, "CPU", {"INFERENCE_NUM_THREADS": 2})


def _body(model, feeds):
    session = onnxruntime.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return session.run(None, feeds)[0]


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


def test_kernel_equals_the_onnx_body_on_random_inputs(library):
    model, feeds = _graph(), _feeds(np.random.default_rng(0))
    got = _native(library, model)(feeds)[0]
    np.testing.assert_allclose(got, _body(model, feeds), rtol=1e-5, atol=1e-6)
    assert not got[0].any()  # no valid neighbour: 0


def test_kernel_equals_the_onnx_body_for_any_head_width(library):
    model = _graph(channels=60, heads=5)  # dh = 12: the generic width
    feeds = _feeds(np.random.default_rng(1), channels=60)
    np.testing.assert_allclose(_native(library, model)(feeds)[0], _body(model, feeds), rtol=1e-5, atol=1e-6)


def test_int32_indices_give_the_int64_result(library):
    from onnx import TensorProto

    model, feeds = _graph(), _feeds(np.random.default_rng(2))
    want = _native(library, model)(feeds)[0]
    narrow = _graph()
    narrow.graph.input[3].type.tensor_type.elem_type = TensorProto.INT32
    got = _native(library, narrow)({**feeds, "nbr_idx": feeds["nbr_idx"].astype(np.int32)})[0]
    np.testing.assert_array_equal(got, want)


def test_an_invalid_neighbours_rows_are_never_read(library):
    feeds = _feeds(np.random.default_rng(3))
    feeds["nbr_idx"][~feeds["nbr_valid"]] = ROWS - 1  # every invalid neighbour points at the last row
    feeds["nbr_idx"][feeds["nbr_valid"]] %= ROWS - 1  # no valid one does
    feeds["keys"][ROWS - 1] = np.nan
    feeds["vals"][ROWS - 1] = np.nan
    assert np.isfinite(_native(library, _graph())(feeds)[0]).all()


def test_an_index_outside_the_tables_raises_naming_it(library):
    feeds = _feeds(np.random.default_rng(4))
    feeds["nbr_idx"][3, 2] = ROWS
    with pytest.raises(RuntimeError, match=r"nbr_idx\[3, 2\] = 23 is outside the tables' 23 rows"):
        _native(library, _graph())(feeds)


def _attention_inputs(decoder_path, check_path) -> list[tuple[int, dict[str, np.ndarray]]]:
    """Every NeighbourAttention node's heads and inputs in the decoder on the stored check frame (ONNX
    Runtime)."""
    import onnx
    from onnx import TensorProto, helper

    model = onnx.load(str(decoder_path))
    nodes = [n for n in model.graph.node if n.op_type == "NeighbourAttention"]
    names = ("q", "keys", "vals", "nbr_idx", "nbr_valid")
    types = (TensorProto.FLOAT, TensorProto.FLOAT, TensorProto.FLOAT, TensorProto.INT64, TensorProto.BOOL)
    have = {o.name for o in model.graph.output}
    for n in nodes:
        model.graph.output.extend(
            helper.make_tensor_value_info(i, t, None) for i, t in zip(n.input, types) if i not in have
        )
        have |= set(n.input)
    frame = np.load(check_path)
    feeds = {k[3:]: frame[k] for k in frame.files if k.startswith("in.")}
    session = onnxruntime.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    values = dict(zip([o.name for o in session.get_outputs()], session.run(None, feeds)))
    # ORT's int64 arrays are numpy longlong, which OpenVINO's feeds do not take: np.int64 (long)
    cast = {"nbr_idx": np.int64}
    return [
        (
            next(a.i for a in n.attribute if a.name == "heads"),
            {k: values[i].astype(cast.get(k, values[i].dtype)) for k, i in zip(names, n.input)},
        )
        for n in nodes
    ]


def test_kernel_equals_the_onnx_body_on_a_stored_frames_decoder_inputs(library, tiny_export):
    from sparc.runtime.engine.manifest import Manifest

    manifest = Manifest.load(tiny_export)
    nodes = _attention_inputs(
        manifest.graph_path("fusion_decoder", "fp32"), manifest.check_data("fusion_decoder")[0]
    )
    assert nodes, "the decoder has no NeighbourAttention node: export with --ops custom"
    for heads, feeds in nodes:
        (q, c), (r, _), k = feeds["q"].shape, feeds["keys"].shape, feeds["nbr_idx"].shape[1]
        model = _graph(q, r, c, k, heads)
        np.testing.assert_allclose(
            _native(library, model)(feeds)[0], _body(model, feeds), rtol=1e-4, atol=1e-5
        )
