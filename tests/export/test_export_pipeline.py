"""sparc-export end to end on a reduced tiny checkpoint: graphs, parity over frames, manifest."""

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from sparc.config import reduced_config
from sparc.export import ops as xo
from sparc.export.chains import run_chain
from sparc.export.checks import Report
from sparc.export.cli import main
from sparc.export.graphs import interface_mismatches
from sparc.export.pipeline import ExportOptions, run
from sparc.model import build_model
from sparc.reference import TorchReference
from sparc.runtime.engine.manifest import Manifest
from sparc.spec import COUNTER_OUTPUTS, GRAPH_NAMES, VIEWS_DROPPED, graph_specs
from sparc.spec import DEFAULT_PRECISIONS as PRECISIONS
from sparc.synth.frames import synthetic_frames

from .conftest import reuse_fp32_graphs

torch.set_num_threads(2)


@pytest.fixture(scope="module")
def checkpoint(shared_checkpoint):
    return shared_checkpoint


@pytest.fixture(scope="module")
def export(shared_export):
    """(exit code, export folder) of the shared default export (conftest.py)."""
    return shared_export[:2]


@pytest.fixture(scope="module")
def console(shared_export) -> list[str]:
    """What that export printed."""
    return shared_export[2]


def _session(path):
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def test_export_succeeds_and_publishes_a_complete_directory(export):
    code, out = export
    assert code == 0
    assert sorted(p.name for p in out.parent.iterdir()) == ["tiny"]  # no partial or failed folders
    m = Manifest.load(out)
    m.verify_files()
    assert m.precisions == list(PRECISIONS) and m.ops_mode == "custom" and m.opset == 18


def test_manifest_matches_the_declared_graph_specs(export):
    m = Manifest.load(export[1])
    for prec in m.precisions:
        assert m.graph_specs(prec) == graph_specs(m.config, prec)
        for g in GRAPH_NAMES:
            model = onnx.load(str(m.graph_path(g, prec)))
            assert interface_mismatches(model, m.graph_spec(g, prec)) == []
            onnx.checker.check_model(model, full_check=True)


def test_validation_passed_for_every_graph_output_and_precision(export):
    from sparc.export.validate import DETECTION_OUTPUTS, DETECTIONS, MEMORY_OUTPUTS

    v = Manifest.load(export[1]).validation
    assert v["passed"] and "frames 0..2" in v["frames"]
    gating = {(c["graph"], c["output"], c["source"]) for c in v["checks"] if c["gating"]}
    same32 = "onnxruntime fp32 vs torch fp32, same inputs"
    chain16 = "onnxruntime fp16 chain vs torch fp32 chain"
    # FP32 on the same inputs: every tensor output, the ranked detection list at detection level; the
    # pushed memory is judged through the chain's detections
    want = {
        (g, t.name, same32)
        for g, spec in graph_specs(Manifest.load(export[1]).config, "fp32").items()
        for t in spec.outputs
        if t.name not in {*COUNTER_OUTPUTS, *DETECTION_OUTPUTS, *MEMORY_OUTPUTS}
    }
    # FP16: its chain's detections (tensor rows are diagnostics)
    want |= {("fusion_decoder", DETECTIONS, same32), ("fusion_decoder", DETECTIONS, chain16)}
    assert gating == want
    assert all(c["passed"] for c in v["checks"] if c["gating"])
    assert {d["source"] for d in v["detection"] if d["gating"]} == {
        "onnxruntime fp32 chain vs torch fp32 chain",
        chain16,
    }


def test_views_dropped_is_compared_exactly_without_gating_the_export(export):
    checks = [c for c in Manifest.load(export[1]).validation["checks"] if c["output"] == VIEWS_DROPPED]
    assert checks and all(c["tol"] == "exact" and not c["gating"] for c in checks)
    assert all(c["passed"] for c in checks)  # the synthetic ring of 6 cameras: 0 in torch and ORT


def test_fp16_kept_nodes_are_recorded_with_reasons(export):
    m = Manifest.load(export[1])
    kept = m.kept_fp32("fp16")
    assert kept and all(k["reason"] and k["op_type"] and k["graph"] in GRAPH_NAMES for k in kept)
    decoder16 = onnx.load(str(m.graph_path("fusion_decoder", "fp16")))
    names = {n.name for n in decoder16.graph.node}
    assert {k["node"] for k in kept if k["graph"] == "fusion_decoder"} <= names
    assert m.data["validation"]["fp16_decisions"]["fusion_decoder"][0]["group"] == "all candidates FP32"


def test_custom_ops_are_recorded_and_present(export):
    m = Manifest.load(export[1])
    ops = {c["name"]: c["graphs"] for c in m.custom_ops}
    assert "fusion_decoder" in ops["TopKGather"] and "fusion_decoder" in ops["ColumnTopK"]
    decoder = onnx.load(str(m.graph_path("fusion_decoder", "fp32")))
    assert set(xo.used_ops(decoder)) == {
        "KNN",
        "ColumnTopK",
        "TopKGather",
        "BilinearBagSum",
        "NeighbourAttention",
    }


def _frame_feeds(cfg, graph, prec="fp32"):
    specs = graph_specs(cfg, prec)
    chain = run_chain(TorchReference(build_model(cfg)).run_graph, cfg, "fp32", synthetic_frames(cfg, 1))
    frame = synthetic_frames(cfg, 1)[0]
    state = {t.name: np.zeros(t.shape, t.dtype) for t in specs["fusion_decoder"].state_inputs}
    available = {**frame, **state, **chain[0]}
    return {t.name: available[t.name].astype(t.dtype) for t in specs[graph].inputs}


@pytest.mark.parametrize("graph", ["radar_encoder", "fusion_decoder"])
def test_custom_and_standard_graphs_give_identical_outputs(export, graph):
    m = Manifest.load(export[1])
    custom = onnx.load(str(m.graph_path(graph, "fp32")))
    standard = xo.inline_sparc(custom)
    assert xo.domains(standard) <= {"", "ai.onnx"} and xo.used_ops(custom)
    feeds = _frame_feeds(m.config, graph)
    for a, b in zip(
        _session(m.graph_path(graph, "fp32")).run(None, feeds),
        ort.InferenceSession(standard.SerializeToString(), providers=["CPUExecutionProvider"]).run(
            None, feeds
        ),
    ):
        np.testing.assert_array_equal(a, b)


def _grid_sample_op():
    """onnx.reference's GridSample, vectorised for the case the decoder uses (4-D, bilinear, zero padding,
    align_corners=0): the reference loops in Python per output element, hours on the decoder."""
    from onnx.reference.op_run import OpRun

    class GridSample(OpRun):
        def _run(self, x, grid, align_corners=None, mode=None, padding_mode=None):
            assert (align_corners or 0, mode, padding_mode) == (0, "bilinear", "zeros"), (mode, padding_mode)
            n, _, h, w = x.shape
            px, py = ((grid[..., 0] + 1) * w - 1) / 2, ((grid[..., 1] + 1) * h - 1) / 2  # (N, Ho, Wo) pixels
            x0, y0 = np.floor(px), np.floor(py)
            out = 0.0
            for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
                xi, yi = x0 + dx, y0 + dy
                weight = (1 - np.abs(px - xi)) * (1 - np.abs(py - yi))  # (N, Ho, Wo)
                weight = weight * ((xi >= 0) & (xi < w) & (yi >= 0) & (yi < h))
                xc, yc = np.clip(xi, 0, w - 1).astype(np.int64), np.clip(yi, 0, h - 1).astype(np.int64)
                corner = x[np.arange(n)[:, None, None], :, yc, xc]  # (N, Ho, Wo, C)
                out = out + np.moveaxis(corner, -1, 1) * weight[:, None]  # (N, C, Ho, Wo)
            return (np.asarray(out, dtype=x.dtype),)

    return GridSample


@pytest.mark.parametrize("graph", GRAPH_NAMES)
def test_standard_graphs_run_in_reference_evaluator(export, checkpoint, graph):
    """onnx.reference on the standard-mode graph reproduces torch on frame 1 (memory from frame 0)."""
    from onnx.reference import ReferenceEvaluator

    from sparc.checkpoint import load_model
    from sparc.export.validate import aligned, tolerance_for

    m = Manifest.load(export[1])
    model = load_model(checkpoint)
    frames = synthetic_frames(m.config, 2)
    chain = run_chain(TorchReference(model).run_graph, m.config, "fp32", frames)
    spec = graph_specs(m.config)[graph]
    state = {i: chain[0][o] for i, o in graph_specs(m.config)["fusion_decoder"].state_pairs()}
    available = {**frames[1], **state, **chain[1]}
    standard = xo.inline_sparc(onnx.load(str(m.graph_path(graph, "fp32"))))
    got = dict(
        zip(
            spec.output_names,
            ReferenceEvaluator(standard, new_ops=[_grid_sample_op()]).run(
                None, {t.name: available[t.name] for t in spec.inputs}
            ),
        )
    )
    want = {t.name: chain[1][t.name] for t in spec.outputs}
    got, groups = aligned(graph, want, got, "fp32")
    for t in spec.outputs:
        if t.name in groups:
            assert groups[t.name].agree >= 0.98
        elif t.dtype in ("float32", "float16"):
            assert np.abs(got[t.name] - want[t.name]).max() <= tolerance_for("fp32", t.name).limit(
                float(np.abs(want[t.name]).max())
            )
        else:
            np.testing.assert_array_equal(got[t.name], want[t.name])


def test_checkpoint_of_another_variant_is_refused(checkpoint, tmp_path, capsys):
    out = tmp_path / "exp"
    assert main([str(checkpoint), "-o", str(out), "--variant", "base"]) == 2
    assert "variant 'tiny', expected 'base'" in capsys.readouterr().err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_corrupted_checkpoint_fails_cleanly(checkpoint, tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(checkpoint.read_bytes()[:1000])
    out = tmp_path / "exp"
    assert main([str(bad), "-o", str(out)]) == 2
    assert "corrupted or truncated" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.pt"]


def test_failed_validation_publishes_nothing(checkpoint, tmp_path, monkeypatch):
    import sparc.export.pipeline as pipeline

    def fake_fp32(model, opts, tmp, log):
        (tmp / "fp32").mkdir()
        (tmp / "fp32" / "camera_backbone.onnx").write_bytes(b"x")
        return {}

    monkeypatch.setattr(pipeline, "export_fp32", fake_fp32)
    monkeypatch.setattr(pipeline, "recording_frames", lambda *a, **k: ([], "none"))
    monkeypatch.setattr(pipeline, "run_chain", lambda *a, **k: [])
    monkeypatch.setattr(pipeline, "export_fp16", lambda *a, **k: {"kept": [], "decisions": {}})
    failing = Report(detection=[{"passed": False}])
    monkeypatch.setattr(pipeline, "validate", lambda *a, **k: failing)
    out = tmp_path / "exp"
    assert run(ExportOptions(checkpoint=str(checkpoint), out_dir=str(out)), log=lambda m: None) == 1
    assert list(tmp_path.iterdir()) == []


def test_existing_export_is_not_overwritten_without_force(export, checkpoint, capsys):
    _, out = export
    before = (out / "manifest.json").read_bytes()
    assert main([str(checkpoint), "-o", str(out)]) == 3
    assert "--force" in capsys.readouterr().err
    assert (out / "manifest.json").read_bytes() == before
    json.loads(before)


def test_console_shows_one_summary_row_per_graph_and_precision(console):
    text = "\n".join(console)
    for graph in GRAPH_NAMES:
        assert sum(line.lstrip().startswith(graph) for line in text.splitlines()) == len(PRECISIONS)


def test_console_ends_validation_with_the_verdict_line(console):
    assert any(line.startswith("validation PASSED") for line in console)


def test_console_has_no_per_output_rows_without_verbose(console):
    text = "\n".join(console)
    assert "Validating" not in text and "(not gating)" not in text and "max rel" not in text


def test_report_file_holds_every_output_row(export):
    from sparc.export.pipeline import REPORT_NAME

    text = (export[1] / REPORT_NAME).read_text()
    for prec in PRECISIONS:
        for name in graph_specs(reduced_config("tiny"), prec)["fusion_decoder"].output_names:
            assert f"]{name} " in text
    assert "Detections [onnxruntime fp16 chain vs torch fp32 chain]" in text


def test_check_frames_hold_each_graphs_inputs_and_torch_outputs(export, checkpoint):
    """The check frame of every graph: its spec inputs and the torch FP32 outputs on them."""
    from sparc.checkpoint import load_model
    from sparc.runtime.engine.backends.openvino_check import load_check_frame

    m = Manifest.load(export[1])
    ref = TorchReference(load_model(str(checkpoint)).eval())
    for g, spec in graph_specs(m.config, "fp32").items():
        path, _ = m.check_data(g)
        feeds, outs = load_check_frame(path)
        assert sorted(feeds) == sorted(spec.input_names) and sorted(outs) == sorted(spec.output_names)
        with torch.no_grad():
            again = ref.run_graph(g, feeds)
        for name in spec.output_names:
            np.testing.assert_allclose(again[name], outs[name], atol=1e-5, err_msg=f"{g} {name}")


def test_a_modified_check_frame_is_refused(export, tmp_path):
    import shutil

    from sparc.runtime.engine.manifest import ManifestError

    copy = tmp_path / "copy"
    shutil.copytree(export[1], copy)
    with open(copy / "check" / "radar_encoder.npz", "ab") as f:
        f.write(b"x")
    with pytest.raises(ManifestError, match="radar_encoder.npz does not match its SHA-256"):
        Manifest.load(copy).check_data("radar_encoder")


def _decoder_layer_weight(model: onnx.ModelProto) -> onnx.TensorProto:
    """The output projection of the decoder's second layer's local self-attention: what it adds to the
    residual stream reaches every query's features. (The feed-forward weights reach the graph folded
    into unnamed constants by the rank-3 residual stream, so a named projection is used.)"""
    return next(i for i in model.graph.initializer if i.name == "layers.1.lsa.out_proj.weight")


def test_fp32_gate_fails_a_decoder_with_one_weight_changed(export, checkpoint, tmp_path):
    from onnx import numpy_helper

    from sparc.checkpoint import load_model
    from sparc.export.chains import ort_runner, run_isolated
    from sparc.export.frames import recording_frames
    from sparc.export.validate import DETECTIONS, compare_chains

    model = load_model(str(checkpoint)).eval()
    frames, _ = recording_frames(model.cfg, None, 3, None)
    with torch.no_grad():
        ref = run_chain(TorchReference(model).run_graph, model.cfg, "fp32", frames)
    dec = onnx.load(str(export[1] / "fp32" / "fusion_decoder.onnx"))
    w = _decoder_layer_weight(dec)
    arr = numpy_helper.to_array(w).copy()
    j = np.unravel_index(np.abs(arr).argmax(), arr.shape)
    arr[j] = -arr[j]  # one weight of a decoder layer, sign flipped
    w.CopyFrom(numpy_helper.from_array(arr, w.name))
    onnx.save(dec, str(tmp_path / "fusion_decoder.onnx"))
    paths = {g: str(export[1] / "fp32" / f"{g}.onnx") for g in GRAPH_NAMES}
    same = run_isolated(
        ort_runner({**paths, "fusion_decoder": str(tmp_path / "fusion_decoder.onnx")}),
        model.cfg,
        "fp32",
        frames,
        ref,
    )
    checks = compare_chains(model.cfg, ref, same, "fp32", "one weight changed")
    det = next(c for c in checks if c.output == DETECTIONS)
    assert det.gating and not det.passed


def test_a_manifest_without_failed_precisions_loads(export, tmp_path):
    data = json.loads((export[1] / "manifest.json").read_text())
    data.pop("failed_precisions")
    (tmp_path / "manifest.json").write_text(json.dumps(data))
    assert Manifest.load(tmp_path).failed_precisions == {}


@pytest.mark.slow
def test_a_failed_fp16_rung_leaves_fp32_published_and_says_why(checkpoint, export, tmp_path, monkeypatch):
    import sparc.export.tolerance as tolerance
    from sparc.export.publish import EXIT_PARTIAL

    # an FP16 detection gate no FP16 chain meets: more than every detection matched
    monkeypatch.setitem(
        tolerance.DETECTION_TOLERANCES, "fp16", {"matched": 1.01, "centre_m_p95": 0.2, "score_p99": 0.02}
    )
    out, console = tmp_path / "exp", []
    with reuse_fp32_graphs(export[1]):
        code = run(ExportOptions(checkpoint=str(checkpoint), out_dir=str(out)), log=console.append)
    assert code == EXIT_PARTIAL
    m = Manifest.load(out)
    m.verify_files()
    assert m.precisions == ["fp32"] and not (out / "fp16").exists()
    assert "detections" in m.failed_precisions["fp16"]
    assert any(line.startswith("published: fp32; NOT published (failed): fp16: ") for line in console)
