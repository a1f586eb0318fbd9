"""INT8 calibration (sparc.export.calibration): every method's activation ranges from one pass."""

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from sparc.export import calibration as C


def _matmul_graph() -> onnx.ModelProto:
    w = numpy_helper.from_array(np.random.default_rng(0).normal(size=(8, 4)).astype(np.float32), "w")
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["x", "w"], ["y"], name="mm"), helper.make_node("Relu", ["y"], ["z"])],
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [16, 8])],
        [helper.make_tensor_value_info("z", TensorProto.FLOAT, [16, 4])],
        [w],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    return onnx.shape_inference.infer_shapes(model)


def _feeds(n: int = 6) -> list[dict]:
    rng = np.random.default_rng(1)
    return [{"x": rng.normal(size=(16, 8)).astype(np.float32)} for _ in range(n)]


def test_one_pass_writes_every_method(tmp_path):
    from onnxruntime.quantization.calibrate import load_tensors_data

    files = C.activation_ranges(_matmul_graph(), iter(_feeds()), ("MatMul",), tmp_path)
    assert list(files) == list(C.CALIBRATION_METHODS)
    assert all("x" in load_tensors_data(p).data for p in files.values())


def test_minmax_is_the_range_over_every_frame(tmp_path):
    from onnxruntime.quantization.calibrate import load_tensors_data

    feeds = _feeds()
    files = C.activation_ranges(_matmul_graph(), iter(feeds), ("MatMul",), tmp_path)
    low, high = load_tensors_data(files["MinMax"]).data["x"].range_value
    xs = np.stack([f["x"] for f in feeds])
    assert (float(low), float(high)) == (float(xs.min()), float(xs.max()))


def test_percentiles_clip_inside_the_minmax_range(tmp_path):
    from onnxruntime.quantization.calibrate import load_tensors_data

    files = C.activation_ranges(_matmul_graph(), iter(_feeds()), ("MatMul",), tmp_path)
    high = {k: float(load_tensors_data(p).data["x"].range_value[1]) for k, p in files.items()}
    assert high["Percentile 99.99"] <= high["Percentile 99.999"] <= high["MinMax"] * 1.001


def _abs_hist(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.abs(x)
    return np.histogram(a, bins=C.PERCENTILE_BINS, range=(0.0, float(a.max())))


def test_entropy_keeps_a_mostly_zero_relu_output_nearly_whole():
    x = np.maximum(np.random.default_rng(0).normal(size=1_000_000) - 1.5, 0.0)  # 93% exact zeros
    hist, edges = _abs_hist(x)
    assert C.entropy_threshold(hist, edges) >= 0.5 * x.max()


def test_entropy_clips_a_heavy_tail():
    x = np.random.default_rng(0).standard_t(3, size=1_000_000)
    hist, edges = _abs_hist(x)
    t = C.entropy_threshold(hist, edges)
    assert np.percentile(np.abs(x), 99.9) < t < 0.25 * np.abs(x).max()


def test_ranges_are_the_same_whatever_the_pass_size(tmp_path):
    from onnxruntime.quantization.calibrate import load_tensors_data

    one = C.activation_ranges(_matmul_graph(), iter(_feeds()), ("MatMul", "Relu"), tmp_path / "one")
    many = C.activation_ranges(
        _matmul_graph(), lambda: iter(_feeds()), ("MatMul", "Relu"), tmp_path / "many", pass_mb=1e-6
    )
    for label in C.CALIBRATION_METHODS:
        a, b = load_tensors_data(one[label]).data, load_tensors_data(many[label]).data
        assert sorted(a) == sorted(b) == ["x", "y", "z"]
        assert all(a[n].range_value == b[n].range_value for n in a)


def test_a_pass_holds_at_most_its_budget_of_tensors():
    model = onnx.shape_inference.infer_shapes(_matmul_graph())
    passes = C._calibration_passes(model, ("MatMul", "Relu"), budget=16 * 8 * 4)  # one x per pass
    assert passes == [["x"], ["y", "z"]]  # y and z: 16 x 4 floats each
