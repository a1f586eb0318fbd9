"""The INT8 rung: static QDQ graphs calibrated on the validation frames, sensitive nodes kept FP32."""

import numpy as np
import onnx
import pytest
import torch

from sparc.checkpoint import save_model
from sparc.export import int8 as xi
from sparc.export.batchnorm import fold_batchnorm
from sparc.export.calibration import activation_ranges
from sparc.export.frames import recording_frames
from sparc.export.pipeline import ExportOptions, run
from sparc.export.precision import activation_matmuls, candidate_groups
from sparc.export.qat import conv_modules, qat_overrides, read_qat_meta
from sparc.export.validate import judged_error, tolerance_for
from sparc.model import build_model
from sparc.runtime.engine.backends import ort_sessions
from sparc.runtime.engine.manifest import Manifest
from sparc.train import qat

from .conftest import reuse_fp32_graphs

torch.set_num_threads(2)
LOG: list[str] = []  # what the export printed
METHODS = ("MinMax", "Entropy")  # two of the four, to keep the fixture cheap
WEIGHTED = ("Conv", "MatMul", "Gemm")
# The fixture's one recording: validation frames (scene 0) and the calibration set (one frame per scene)
SCENES, FRAMES = 2, 3


@pytest.fixture(scope="module")
def export(shared_checkpoint, shared_export, tmp_path_factory):
    from sparc.checkpoint import load_model
    from sparc.export.frames import generated_format
    from sparc.synth import make_recording

    model, ckpt = load_model(shared_checkpoint), shared_checkpoint
    out = tmp_path_factory.mktemp("export") / "tiny"
    rec = tmp_path_factory.mktemp("recording")
    make_recording(rec, scenes=SCENES, frames=FRAMES, seed=0, format=generated_format(model.cfg))
    opts = ExportOptions(
        checkpoint=str(ckpt),
        out_dir=str(out),
        precisions=("fp32", "int8"),
        validate_data=str(rec),
        frames=FRAMES,
        accuracy=False,  # the accuracy gate has its own tests (test_accuracy.py)
        calibration_data=str(rec),
        calibration_frames=SCENES,
        calibration_methods=METHODS,
    )
    with reuse_fp32_graphs(shared_export[1]):  # the same checkpoint's FP32 graphs, not traced again
        code = run(opts, log=LOG.append)
    return code, out, model.cfg, rec


def _run(path, feeds):
    s = ort_sessions.create_session(
        path if isinstance(path, onnx.ModelProto) else str(path),
        intra_op_threads=2,
        allow_spinning=False,
        log_severity=3,
    )
    names = [o.name for o in s.get_outputs()]
    return dict(zip(names, s.run(names, {i.name: feeds[i.name] for i in s.get_inputs()})))


def test_int8_export_passes_detection_level_validation(export):
    code, out, _, _ = export
    assert code == 0, "\n".join(LOG)
    m = Manifest.load(out)
    assert m.precisions == ["fp32", "int8"]
    det = [d for d in m.validation["detection"] if d["precision"] == "int8"]
    assert det and all(d["passed"] for d in det)


def test_quantised_camera_convs_within_int8_tolerance_of_fp32(export, tmp_path):
    """The quantiser really quantises (per-channel Conv weights, calibrated on the frames), within the
    INT8 feature tolerance; whether the export keeps it is the detection-level decision below."""
    _, out, cfg, rec = export
    m = Manifest.load(out)
    spec = m.graph_spec("camera_backbone", "fp32")
    model32 = xi.standard_form(onnx.load(str(m.graph_path("camera_backbone", "fp32"))))
    frames = recording_frames(cfg, rec, 3)[0]
    ranges = activation_ranges(model32, ({"images": f["images"]} for f in frames), ("Conv",), tmp_path)
    model8 = xi.quantize_graph(model32, ("Conv",), set(xi.fixed_fp32(model32, spec)), ranges["MinMax"])
    assert sum(n.op_type == "DequantizeLinear" for n in model8.graph.node) > 0
    ref = _run(m.graph_path("camera_backbone", "fp32"), frames[0])
    got = _run(model8, frames[0])
    for name, r in ref.items():
        score, what = judged_error(r, got[name], tolerance_for("int8", name))
        assert score <= 1.0, f"{name}: {what}"


def test_upstream_groups_are_judged_through_the_fp32_decoder(export):
    decisions = Manifest.load(export[1]).validation["int8_decisions"]
    for graph in ("camera_backbone", "radar_encoder"):
        tried = [t for d in decisions[graph] for t in d.get("trials", ())]
        assert tried and all("rows agreeing" in t["measured_in_int8"] for t in tried), tried


def test_int8_graphs_quantised_where_decided(export):
    m = Manifest.load(export[1])
    for graph, decisions in m.validation["int8_decisions"].items():
        model8 = onnx.load(str(m.graph_path(graph, "int8")))
        quantised = sum(n.op_type == "DequantizeLinear" for n in model8.graph.node) > 0
        assert quantised == any(d.get("decision") == "int8" for d in decisions), graph


def test_excluded_nodes_are_recorded_with_reasons(export):
    m = Manifest.load(export[1])
    kept = m.kept_fp32("int8")
    assert kept and all(k["reason"] and k["node"] and k["op_type"] for k in kept)
    assert {k["graph"] for k in kept} >= {"fusion_decoder"}
    decisions = m.validation["int8_decisions"]
    assert set(decisions) == {"camera_backbone", "radar_encoder", "fusion_decoder"}
    assert all(d.get("trials") for ds in decisions.values() for d in ds if "decision" in d)


def test_decoder_geometry_gets_no_quantised_inputs(export):
    _, out, cfg, _ = export
    m = Manifest.load(out)
    model32 = xi.standard_form(onnx.load(str(m.graph_path("fusion_decoder", "fp32"))))
    geometry = candidate_groups(model32, m.graph_spec("fusion_decoder", "fp32"))["geometry"]
    model8 = onnx.load(str(m.graph_path("fusion_decoder", "int8")))
    dq = {o for n in model8.graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    fed = [n.name for n in model8.graph.node if n.name in geometry and any(i in dq for i in n.input)]
    assert len(geometry) > 10 and fed == []


def test_decoder_attention_matmuls_stay_fp32(export):
    m = Manifest.load(export[1])
    model32 = xi.standard_form(onnx.load(str(m.graph_path("fusion_decoder", "fp32"))))
    attention = activation_matmuls(model32)
    model8 = onnx.load(str(m.graph_path("fusion_decoder", "int8")))
    dq = {o for n in model8.graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    fed = [n.name for n in model8.graph.node if n.name in attention and any(i in dq for i in n.input)]
    assert attention and fed == []


def test_calibration_set_spans_the_recordings_scenes(export):
    record = Manifest.load(export[1]).validation["int8_calibration"]
    frames = record["frames"]
    assert frames.startswith(f"{SCENES} frames of ") and f"each of its {SCENES} scenes" in frames
    assert record["scheme"]["selection"] == "sparc.export.int8.qdq_nodes"


def test_every_calibration_method_is_tried_on_a_graphs_first_group(export):
    for graph, decisions in Manifest.load(export[1]).validation["int8_decisions"].items():
        first = next(d for d in decisions if d.get("trials"))
        assert [t["calibration"] for t in first["trials"]][: len(METHODS)] == list(METHODS), graph


def test_quantised_nodes_are_the_qdq_selection(export):
    """The Conv/MatMul/Gemm nodes with quantised weights in each INT8 graph are exactly `qdq_nodes` of
    the chosen op types minus the kept nodes: the selection quantisation-aware training imports (as a
    multiset: the quantiser writes its graph in its own topological order)."""
    m = Manifest.load(export[1])
    for graph, decisions in m.validation["int8_decisions"].items():
        chosen = [
            o for o in next(d for d in decisions if d["group"] == "chosen")["op_types"] if o in WEIGHTED
        ]
        kept = {k["node"] for k in m.kept_fp32("int8") if k["graph"] == graph}
        model32 = xi.standard_form(onnx.load(str(m.graph_path(graph, "fp32"))))
        weights = {i.name for i in model32.graph.initializer}
        by_name = {n.name: n for n in model32.graph.node}
        want = [
            n
            for n in xi.qdq_nodes(model32, tuple(chosen), kept, fused=False)
            if by_name[n].input[1] in weights
        ]
        model8 = onnx.load(str(m.graph_path(graph, "int8")))
        inits8 = {i.name for i in model8.graph.initializer}
        dq = {
            o
            for n in model8.graph.node
            if n.op_type == "DequantizeLinear" and n.input[0] in inits8
            for o in n.output
        }
        got = [n.name for n in model8.graph.node if n.op_type in chosen and n.input[1] in dq]
        assert sorted(got) == sorted(want), graph


def _chain_of_matmuls(names=("a", "b", "c", "d")) -> onnx.ModelProto:
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    nodes, inits, x = [], [], "x"
    for n in names:
        inits.append(numpy_helper.from_array(rng.normal(size=(8, 8)).astype(np.float32), f"w_{n}"))
        nodes.append(helper.make_node("MatMul", [x, f"w_{n}"], [f"y_{n}"], name=n))
        x = f"y_{n}"
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [4, 8])],
        [helper.make_tensor_value_info(x, TensorProto.FLOAT, [4, 8])],
        inits,
    )
    return onnx.shape_inference.infer_shapes(
        helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    )


def _weight_quantised(model: onnx.ModelProto, node: str) -> bool:
    dq = {o for n in model.graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    return any(n.name == node and n.input[1] in dq for n in model.graph.node)


def test_sweep_keeps_the_sensitive_node_fp32_and_the_rest_int8(tmp_path):
    model = _chain_of_matmuls()
    feeds = [{"x": np.random.default_rng(i).normal(size=(4, 8)).astype(np.float32)} for i in range(3)]
    ranges = activation_ranges(model, iter(feeds), ("MatMul",), tmp_path)

    def trial(m):  # node "b" in INT8 breaks the verdict, the others do not
        return xi.Measurement(3.0 if _weight_quantised(m, "b") else 0.5, "fake")

    t = xi.Trials(model, ranges, trial, lambda _: None, "g", ("MinMax",))
    nodes = ["a", "b", "c", "d"]
    ranked = xi.sweep(t, ("MatMul",), set(), nodes, "MinMax", (), "matmul")
    assert ranked[0][1] == ["b"] and all(s < 1 for s, _, _ in ranked[1:])
    base = trial(model)
    q, m, kept, _ = xi.keep_worst(t, ("MatMul",), set(), ranked, "MinMax", nodes, base, base, True)
    assert kept == [["b"]] and m.score <= 1.0
    assert [n for n in nodes if _weight_quantised(q, n)] == ["a", "c", "d"]


def _camera32(export):
    """(manifest, camera spec, FP32 camera graph in standard-op form) of the module's export."""
    m = Manifest.load(export[1])
    spec = m.graph_spec("camera_backbone", "fp32")
    return m, spec, xi.standard_form(onnx.load(str(m.graph_path("camera_backbone", "fp32"))))


def test_qat_fake_quantises_exactly_the_convs_the_int8_pass_may_quantise(export):
    _, spec, model32 = _camera32(export)
    fixed = xi.fixed_fp32(model32, spec)
    convs = [n.name for n in model32.graph.node if n.op_type == "Conv" and n.name not in fixed]
    mapped = {path for path, node in conv_modules(model32).items() if node.name not in fixed}
    assert len(mapped) == len(convs) > 0  # every quantisable Conv is a module's
    assert set(qat.quantised_modules(build_model(export[2]), "camera_backbone")) == mapped


def _qat_meta(export, tmp_path) -> tuple[dict, np.ndarray]:
    """(a QAT checkpoint's meta["qat"] as the export reads it, the frame its observers saw)."""
    images = recording_frames(export[2], export[3], 1)[0][0]["images"]
    model = build_model(export[2])
    sim = qat.attach(model)
    with torch.no_grad():
        model.camera(torch.from_numpy(images))  # the observers set every scale
    ckpt = save_model(tmp_path / "qat.pt", model, meta={qat.META_KEY: sim.meta()})
    return read_qat_meta(ckpt), images


def test_qat_checkpoint_scales_round_trip_into_the_qdq_graph(export, tmp_path):
    _, spec, model32 = _camera32(export)
    meta, images = _qat_meta(export, tmp_path)
    folded_model, folded = fold_batchnorm(model32)  # as the INT8 pass quantises it
    ops = ("Conv", *xi.FUSED_ACTIVATIONS)
    ranges = activation_ranges(folded_model, iter([{"images": images}]), ops, tmp_path / "ranges")
    fixed = set(xi.fixed_fp32(folded_model, spec))
    convs = {n.name for n in folded_model.graph.node if n.op_type == "Conv"}
    fused = xi.fused_activations(folded_model, convs, fixed)  # their Conv's output is quantised after them
    gone = {n.input[0] for n in folded_model.graph.node if n.name in fused}
    overrides = qat_overrides(meta, folded_model, "camera_backbone", {f.conv for f in folded})
    model8 = xi.quantize_graph(folded_model, ("Conv",), fixed, ranges["MinMax"], overrides=overrides)
    inits = {i.name: onnx.numpy_helper.to_array(i) for i in model8.graph.initializer}
    # a graph output's QuantizeLinear reads the renamed producer output "<output>_QuantizeLinear_Input"
    quant = {
        n.input[0].removesuffix("_QuantizeLinear_Input"): n
        for n in model8.graph.node
        if n.op_type == "QuantizeLinear"
    }
    nodes, want = conv_modules(folded_model), {}
    for path, sides in meta["graphs"]["camera_backbone"].items():
        # a tensor one Conv writes and another reads had two observers: the first one's scale is used
        want.setdefault(nodes[path].input[0], sides["in"])
        if nodes[path].output[0] not in gone:  # a folded Conv's: after its BatchNorm
            want.setdefault(nodes[path].output[0], sides["out"])
    folded_outs = {n.output[0] for n in folded_model.graph.node if n.name in {f.conv for f in folded}}
    assert folded_outs & set(want)  # the residual branches' Convs: post-BN scales in the graph
    for tensor, (scale, zero) in want.items():
        q = quant[tensor]
        assert inits[q.input[1]] == np.float32(scale) and inits[q.input[2]] == zero, tensor


def test_output_scales_learnt_before_the_batchnorm_are_left_to_calibration(export, tmp_path):
    _, _, model32 = _camera32(export)
    meta, _ = _qat_meta(export, tmp_path)
    for sides in meta["graphs"]["camera_backbone"].values():
        sides.pop("out_after", None)  # as a version-1 checkpoint recorded them
    folded_model, folded = fold_batchnorm(model32)
    overrides = qat_overrides(meta, folded_model, "camera_backbone", {f.conv for f in folded}, log=LOG.append)
    written = {n.name: n.output[0] for n in folded_model.graph.node if n.op_type == "Conv"}
    assert folded and not {written[f.conv] for f in folded} & set(overrides)
    assert any("calibrated" in line for line in LOG)


def _shared_input_graph() -> onnx.ModelProto:
    """x -> MatMul "a" -> y; y read by MatMul "b" and by an Add "g" (a node that stays FP32)."""
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    inits = [numpy_helper.from_array(rng.normal(size=(8, 8)).astype(np.float32), n) for n in ("wa", "wb")]
    nodes = [
        helper.make_node("MatMul", ["x", "wa"], ["y"], name="a"),
        helper.make_node("MatMul", ["y", "wb"], ["z"], name="b"),
        helper.make_node("Add", ["y", "x"], ["g_out"], name="g"),
    ]
    io = lambda n: helper.make_tensor_value_info(n, TensorProto.FLOAT, [4, 8])  # noqa: E731
    graph = helper.make_graph(nodes, "g", [io("x")], [io("z"), io("g_out")], inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def test_fixed_nodes_read_the_unquantised_tensors(tmp_path):
    model = _shared_input_graph()
    feeds = [{"x": np.random.default_rng(i).normal(size=(4, 8)).astype(np.float32)} for i in range(2)]
    ranges = activation_ranges(model, iter(feeds), ("MatMul",), tmp_path)
    q = xi.quantize_graph(model, ("MatMul",), {"g"}, ranges["MinMax"], float_reads={"g"})
    dq = {o for n in q.graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    g = next(n for n in q.graph.node if n.name == "g")
    b = next(n for n in q.graph.node if n.name == "b")
    assert not set(g.input) & dq and b.input[0] in dq


def test_fixed_nodes_read_float_copies_of_quantised_initialisers(tmp_path):
    """A constant read by a quantised MatMul "b" (its weight) and by an Add "g" kept FP32: "g" reads
    the constant's float values, not its INT8 weight's DequantizeLinear."""
    from onnx import TensorProto, helper, numpy_helper

    w = np.random.default_rng(0).normal(size=(8, 8)).astype(np.float32)
    nodes = [
        helper.make_node("MatMul", ["x", "w"], ["z"], name="b"),
        helper.make_node("Add", ["w", "x"], ["g_out"], name="g"),
    ]
    io = lambda n: helper.make_tensor_value_info(n, TensorProto.FLOAT, [8, 8])  # noqa: E731
    graph = helper.make_graph(
        nodes, "g", [io("x")], [io("z"), io("g_out")], [numpy_helper.from_array(w, "w")]
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    feeds = [{"x": np.random.default_rng(i).normal(size=(8, 8)).astype(np.float32)} for i in range(2)]
    ranges = activation_ranges(model, iter(feeds), ("MatMul",), tmp_path)
    q = xi.quantize_graph(model, ("MatMul",), {"g"}, ranges["MinMax"], float_reads={"g"})
    inits = {i.name: onnx.numpy_helper.to_array(i) for i in q.graph.initializer}
    g = next(n for n in q.graph.node if n.name == "g")
    assert g.input[0] in inits and np.array_equal(inits[g.input[0]], w)


def test_a_conv_relu_is_quantised_as_one_node():
    from onnx import TensorProto, helper, numpy_helper

    w = numpy_helper.from_array(np.ones((2, 2, 1, 1), np.float32), "w")
    nodes = [
        helper.make_node("Conv", ["x", "w"], ["c"], name="conv"),
        helper.make_node("Relu", ["c"], ["y"], name="relu"),
        helper.make_node("Relu", ["x"], ["r"], name="input_relu"),  # no Conv before it: not fused
    ]
    io = lambda n: helper.make_tensor_value_info(n, TensorProto.FLOAT, [1, 2, 3, 3])  # noqa: E731
    model = helper.make_model(helper.make_graph(nodes, "g", [io("x")], [io("y"), io("r")], [w]))
    assert xi.qdq_nodes(model, ("Conv",), set()) == ["conv", "relu"]
    assert xi.qdq_nodes(model, ("Conv",), {"conv"}) == []
    assert xi.qdq_nodes(model, ("Conv",), set(), fused=False) == ["conv"]


def _scoped(model: onnx.ModelProto, scopes: dict[str, list[str]]) -> onnx.ModelProto:
    """The model with the torch exporter's name scopes recorded on the named nodes."""
    for node in model.graph.node:
        if node.name in scopes:
            entry = node.metadata_props.add()
            entry.key, entry.value = xi.NAME_SCOPES_KEY, repr(["", *scopes[node.name], node.name])
    return model


def test_a_module_kind_folds_the_layer_index():
    model = _scoped(_chain_of_matmuls(), {"a": ["layers.0", "layers.0.rar.q_proj"], "b": ["layers.3.ffn.2"]})
    kinds = [xi.module_of(n) for n in model.graph.node]
    assert kinds == ["layers.#.rar", "layers.#.ffn", "", ""]


def test_a_large_group_is_swept_by_module_kind(monkeypatch):
    monkeypatch.setattr(xi, "SWEEP_UNITS", 3)
    names = [f"m{i}" for i in range(6)]
    scopes = {n: [f"layers.{i % 2}.ffn" if i < 4 else "head"] for i, n in enumerate(names)}
    model = _scoped(_chain_of_matmuls(names), scopes)
    units = xi.sensitivity_units(names, model)
    assert units == [["m0", "m1", "m2", "m3"], ["m4", "m5"]]
    assert [xi.unit_label(model, u) for u in units] == ["layers.#.ffn (4 nodes)", "head (2 nodes)"]


def test_without_module_records_a_large_group_is_swept_in_runs(monkeypatch):
    monkeypatch.setattr(xi, "SWEEP_UNITS", 3)
    names = [f"m{i}" for i in range(6)]
    units = xi.sensitivity_units(names, _chain_of_matmuls(names))
    assert units == [["m0", "m1"], ["m2", "m3"], ["m4", "m5"]]
