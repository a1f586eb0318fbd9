"""The native OpenVINO GroupedBagSum kernel equals the op's ONNX function body (run by ONNX Runtime) on
random inputs (zero weights, empty bags, any group width), on the decoder's own inputs of a stored frame,
never reads a zero-weight sample's row, and rejects an index outside the table. Skipped with the reason
when this machine cannot build the kernel (no cmake or C++ compiler)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.runtime.engine.backends.native_cases import run_body

openvino = pytest.importorskip("openvino", reason="the openvino extra is not installed")
onnxruntime = pytest.importorskip("onnxruntime")

ROWS, CHANNELS, BAGS, GROUPS, SAMPLES = 40, 64, 7, 4, 12  # D = 16: a specialised width


def _graph(shape=(ROWS, CHANNELS, BAGS, GROUPS, SAMPLES), **options):
    """One sparc::GroupedBagSum node with its model-local function body (rows, channels, bags, groups,
    samples), as the export writes it."""
    from sparc.export.op_models import grouped_bag_sum_model

    return grouped_bag_sum_model(*shape, **options)


def _native(native_library, model):
    """The model compiled by OpenVINO with the extension: the node is the library's operation."""
    core = openvino.Core()
    core.add_extension(str(native_library))
    ov_model = core.read_model(model.SerializeToString())
    assert "GroupedBagSum" in {op.get_type_name() for op in ov_model.get_ops()}
    return core.compile_model(ov_model, "CPU", {"INFERENCE_NUM_THREADS": 2})


def _feeds(rng, rows=ROWS, channels=CHANNELS, bags=BAGS, groups=GROUPS, samples=SAMPLES):
    weights = rng.random((bags, groups, samples)).astype(np.float32)
    weights[rng.random(weights.shape) < 0.5] = 0.0  # half the samples weigh nothing
    weights[0] = 0.0  # an empty bag: every weight zero
    return {
        "table": rng.normal(size=(rows, channels)).astype(np.float32),
        "idx": rng.integers(0, rows, (bags, samples)),
        "weights": weights,
    }


def test_kernel_equals_the_onnx_body_on_random_inputs_with_zero_weights_and_empty_bags(native_library):
    model, feeds = _graph(), _feeds(np.random.default_rng(0))
    got = _native(native_library, model)(feeds)[0]
    np.testing.assert_allclose(got, run_body(model, feeds), rtol=1e-5, atol=1e-5)
    assert not got[0].any()  # the empty bag sums to zero


def test_kernel_equals_the_onnx_body_for_any_group_width(native_library):
    shape = (ROWS, 60, BAGS, 5, SAMPLES)  # D = 12: the generic width
    model, feeds = _graph(shape), _feeds(np.random.default_rng(1), channels=60, groups=5)
    np.testing.assert_allclose(
        _native(native_library, model)(feeds)[0], run_body(model, feeds), rtol=1e-5, atol=1e-5
    )


def test_int32_indices_give_the_int64_result(native_library):
    from onnx import TensorProto

    model, feeds = _graph(), _feeds(np.random.default_rng(4))
    want = _native(native_library, model)(feeds)[0]
    got = _native(native_library, _graph(idx_type=TensorProto.INT32))(
        {**feeds, "idx": feeds["idx"].astype(np.int32)}
    )[0]
    np.testing.assert_array_equal(got, want)


def test_a_zero_weight_samples_row_is_never_read(native_library):
    feeds = _feeds(np.random.default_rng(2))
    feeds["table"][3] = np.nan  # a row only zero-weight samples point at
    feeds["weights"][feeds["idx"][:, None, :].repeat(GROUPS, 1) == 3] = 0.0
    assert np.isfinite(_native(native_library, _graph())(feeds)[0]).all()


def test_an_index_outside_the_table_raises_naming_it(native_library):
    feeds = _feeds(np.random.default_rng(3))
    feeds["idx"][2, 5] = ROWS
    with pytest.raises(RuntimeError, match=r"idx\[2, 5\] = 40 is outside the table's 40 rows"):
        _native(native_library, _graph())(feeds)


def _bag_sum_inputs(decoder_path, check_path) -> list[dict[str, np.ndarray]]:
    """Every GroupedBagSum node's inputs in the decoder as OpenVINO reads it (BilinearBagSum as its corner
    rows into GroupedBagSum) on the stored check frame (ONNX Runtime)."""
    import onnx
    import onnx.inliner
    from onnx import TensorProto, helper

    from sparc.runtime.engine.backends.openvino_graph import BODY_FOR_OPENVINO, use_openvino_bodies

    model = onnx.load(str(decoder_path))
    use_openvino_bodies(model, decoder_path)
    bodies = [("sparc", b) for b in BODY_FOR_OPENVINO.values()]
    model = onnx.inliner.inline_selected_functions(model, bodies, exclude=False)
    nodes = [n for n in model.graph.node if n.op_type == "GroupedBagSum"]
    types = (TensorProto.FLOAT, TensorProto.INT64, TensorProto.FLOAT)
    for n in nodes:
        model.graph.output.extend(helper.make_tensor_value_info(i, t, None) for i, t in zip(n.input, types))
    frame = np.load(check_path)
    feeds = {k[3:]: frame[k] for k in frame.files if k.startswith("in.")}
    session = onnxruntime.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    names = [o.name for o in session.get_outputs()]
    values = dict(zip(names, session.run(None, feeds)))
    # ORT's int64 arrays are numpy longlong, which OpenVINO's feeds do not take: np.int64 (long)
    return [
        {"table": values[t], "idx": values[i].astype(np.int64), "weights": values[w]}
        for t, i, w in (n.input for n in nodes)
    ]


def test_kernel_equals_the_onnx_body_on_a_stored_frames_decoder_inputs(native_library, tiny_export):
    from sparc.runtime.engine.manifest import Manifest

    manifest = Manifest.load(tiny_export)
    layers = _bag_sum_inputs(
        manifest.graph_path("fusion_decoder", "fp32"), manifest.check_data("fusion_decoder")[0]
    )
    assert layers, "the decoder has no GroupedBagSum node: export with --ops custom"
    for feeds in layers:
        r, c = feeds["table"].shape
        b, g, s = feeds["weights"].shape
        model = _graph((r, c, b, g, s))
        np.testing.assert_allclose(
            _native(native_library, model)(feeds)[0], run_body(model, feeds), rtol=1e-4, atol=1e-5
        )
