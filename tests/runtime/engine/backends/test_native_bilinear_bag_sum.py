"""The native OpenVINO BilinearBagSum kernel equals the op's ONNX function body (its GridSample form, run
by ONNX Runtime) on random inputs (samples off the map and between views, zero weights, any group
width, a level after others in the table), equals the corner rows into the native bag sum to rounding,
runs each decoder layer's own inputs of a stored frame, never reads a row no sample weighs, and rejects
a view outside the level. Skipped with the reason when this machine cannot build the kernel."""

from __future__ import annotations

import numpy as np
import pytest

from tests.runtime.engine.backends.native_cases import node_inputs, run_body

openvino = pytest.importorskip("openvino", reason="the openvino extra is not installed")
onnxruntime = pytest.importorskip("onnxruntime")

CAMS, HEIGHT, WIDTH, CHANNELS, BAGS, GROUPS, SAMPLES, OFFSET = 3, 5, 7, 64, 9, 4, 11, 13  # D = 16


def _graph(cams=CAMS, height=HEIGHT, width=WIDTH, channels=CHANNELS, groups=GROUPS, offset=OFFSET):
    """One sparc::BilinearBagSum node with its model-local functions, as the export writes it."""
    from sparc.export.op_models import bilinear_bag_sum_model

    return bilinear_bag_sum_model(cams, height, width, channels, BAGS, groups, SAMPLES, offset=offset)


def _compiled(native_library, model, corners: bool = False):
    """The model compiled by OpenVINO with the extension: the node is the library's BilinearBagSum, or
    (`corners`) its corner rows into the library's GroupedBagSum, as OpenVINO ran it before."""
    import onnx
    import onnx.inliner

    from sparc.runtime.engine.backends.openvino_graph import use_openvino_bodies

    core = openvino.Core()
    core.add_extension(str(native_library))
    if corners:
        use_openvino_bodies(model, "test")
        model = onnx.inliner.inline_selected_functions(
            model, [("sparc", "BilinearBagSumCorners")], exclude=False
        )
    ov_model = core.read_model(model.SerializeToString())
    want = "GroupedBagSum" if corners else "BilinearBagSum"
    assert want in {op.get_type_name() for op in ov_model.get_ops()}
    return core.compile_model(ov_model, "CPU", {"INFERENCE_NUM_THREADS": 2})


def _feeds(rng, cams=CAMS, height=HEIGHT, width=WIDTH, channels=CHANNELS, groups=GROUPS, offset=OFFSET):
    uv = rng.uniform(-0.3, 1.3, (BAGS, SAMPLES, 2)).astype(np.float32)  # some off the map, some on its edge
    uv[:, ::3] = -1.0  # a view the point is not seen in, as the decoder marks it
    uv[1, 0] = (0.0, 1.0)  # on the border: two corners off the map
    weights = rng.random((BAGS, groups, SAMPLES)).astype(np.float32)
    weights[rng.random(weights.shape) < 0.3] = 0.0
    weights[0] = 0.0  # an empty bag
    return {
        "table": rng.normal(size=(offset + cams * height * width, channels)).astype(np.float32),
        "uv": uv,
        "view": rng.integers(0, cams, (BAGS, SAMPLES)),
        "weights": weights,
    }


def test_kernel_equals_the_onnx_body_on_random_inputs(native_library):
    model, feeds = _graph(), _feeds(np.random.default_rng(0))
    got = _compiled(native_library, model)(feeds)[0]
    np.testing.assert_allclose(got, run_body(model, feeds), rtol=1e-5, atol=1e-5)
    assert not got[0].any()  # the empty bag sums to zero


def test_kernel_equals_the_onnx_body_for_any_group_width(native_library):
    model = _graph(channels=60, groups=5)  # D = 12: the generic width
    feeds = _feeds(np.random.default_rng(1), channels=60, groups=5)
    np.testing.assert_allclose(
        _compiled(native_library, model)(feeds)[0], run_body(model, feeds), rtol=1e-5, atol=1e-5
    )


def test_kernel_equals_the_corner_rows_into_the_bag_sum_to_rounding(native_library):
    model, feeds = _graph(), _feeds(np.random.default_rng(2))
    want = _compiled(native_library, _graph(), corners=True)(feeds)[
        0
    ]  # how OpenVINO ran it before the kernel
    np.testing.assert_allclose(_compiled(native_library, model)(feeds)[0], want, rtol=1e-6, atol=2e-7)


def test_int32_views_give_the_int64_result(native_library):
    from onnx import TensorProto

    model, feeds = _graph(), _feeds(np.random.default_rng(3))
    want = _compiled(native_library, model)(feeds)[0]
    narrow = _graph()
    narrow.graph.input[2].type.tensor_type.elem_type = TensorProto.INT32
    got = _compiled(native_library, narrow)({**feeds, "view": feeds["view"].astype(np.int32)})[0]
    np.testing.assert_array_equal(got, want)


def test_a_row_no_sample_weighs_is_never_read(native_library):
    feeds = _feeds(np.random.default_rng(4))
    feeds["table"][:OFFSET] = np.nan  # the rows before the level
    feeds["table"][OFFSET : OFFSET + HEIGHT * WIDTH] = np.nan  # view 0's map ...
    feeds["weights"][np.broadcast_to((feeds["view"] == 0)[:, None], feeds["weights"].shape)] = 0.0
    assert np.isfinite(_compiled(native_library, _graph())(feeds)[0]).all()  # ... only zero weights point at


def test_a_view_outside_the_level_raises_naming_it(native_library):
    feeds = _feeds(np.random.default_rng(5))
    feeds["view"][2, 5] = CAMS
    with pytest.raises(RuntimeError, match=r"view\[2, 5\] = 3 is outside the level's 3 views"):
        _compiled(native_library, _graph())(feeds)


def test_kernel_equals_the_onnx_body_on_a_stored_frames_decoder_inputs(native_library, tiny_export):
    import onnx
    from onnx import TensorProto

    from sparc.export.op_models import bilinear_bag_sum_model
    from sparc.runtime.engine.manifest import Manifest

    manifest = Manifest.load(tiny_export)
    types = (TensorProto.FLOAT, TensorProto.FLOAT, TensorProto.INT64, TensorProto.FLOAT)
    decoder = onnx.load(str(manifest.graph_path("fusion_decoder", "fp32")))
    nodes = node_inputs(decoder, manifest.check_data("fusion_decoder")[0], "BilinearBagSum", types)
    assert nodes, "the decoder has no BilinearBagSum node: export with --ops custom"
    for attrs, values in nodes:
        feeds = dict(zip(("table", "uv", "view", "weights"), values))
        b, g, s = feeds["weights"].shape
        model = bilinear_bag_sum_model(
            attrs["cams"], attrs["height"], attrs["width"], feeds["table"].shape[1], b, g, s, attrs["offset"]
        )
        model.graph.input[0].type.tensor_type.shape.dim[0].dim_value = feeds["table"].shape[0]
        np.testing.assert_allclose(
            _compiled(native_library, model)(feeds)[0], run_body(model, feeds), rtol=1e-4, atol=1e-5
        )
