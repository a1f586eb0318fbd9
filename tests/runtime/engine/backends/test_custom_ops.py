"""Kernel registry: a registered native kernel runs the sparc op; without one the fallback does."""

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from sparc.config import reduced_config
from sparc.runtime.engine.backends import custom_ops as kernels
from sparc.runtime.engine.backends import ort_sessions
from sparc.runtime.engine.backends.custom_ops import Kernel, KernelError
from sparc.runtime.engine.execution import SessionError
from sparc.runtime.engine.manifest import Manifest
from sparc.runtime.engine.manifest_write import write_manifest
from sparc.spec import GRAPH_NAMES

K, DIV = 4, 3
CALLS = {"n": 0}


def _topk_gather_model() -> onnx.ModelProto:
    from sparc.export.ops import function_proto

    node = helper.make_node(
        "TopKGather", ["scores", "table"], ["top", "idx", "rows"], domain="sparc", k=K, row_divisor=DIV
    )
    graph = helper.make_graph(
        [node],
        "g",
        [
            helper.make_tensor_value_info("scores", TensorProto.FLOAT, [12]),
            helper.make_tensor_value_info("table", TensorProto.FLOAT, [4, 2]),
        ],
        [
            helper.make_tensor_value_info("top", TensorProto.FLOAT, [K]),
            helper.make_tensor_value_info("idx", TensorProto.INT64, [K]),
            helper.make_tensor_value_info("rows", TensorProto.FLOAT, [K, 2]),
        ],
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", 18), helper.make_opsetid("sparc", 1)]
    )
    model.functions.append(function_proto("TopKGather", 18))
    return model


@pytest.fixture
def export_dir(tmp_path):
    """An export directory whose three graph files are the one-node TopKGather model."""
    model = _topk_gather_model()
    files = {}
    for g in GRAPH_NAMES:
        onnx.save(model, tmp_path / f"{g}.onnx")
        files[g] = f"{g}.onnx"
    write_manifest(
        tmp_path,
        cfg=reduced_config("tiny"),
        graph_files={"fp32": files},
        ops_mode="custom",
        custom_ops=[{"domain": "sparc", "name": "TopKGather", "graphs": list(GRAPH_NAMES)}],
    )
    kernels.clear_kernels()
    yield Manifest.load(tmp_path)
    kernels.clear_kernels()


def _feeds():
    rng = np.random.default_rng(0)
    return {"scores": rng.random(12).astype(np.float32), "table": rng.normal(size=(4, 2)).astype(np.float32)}


def _expected(feeds):
    idx = np.argsort(-feeds["scores"], kind="stable")[:K]
    return feeds["scores"][idx], idx, feeds["table"][idx // DIV]


def _define_pyop():
    from onnxruntime_extensions import PyOp, onnx_op

    @onnx_op(
        op_type="TopKGather",
        inputs=[PyOp.dt_float, PyOp.dt_float],
        outputs=[PyOp.dt_float, PyOp.dt_int64, PyOp.dt_float],
        attrs={"k": PyOp.dt_int64, "row_divisor": PyOp.dt_int64},
    )
    def topk_gather(scores, table, k, row_divisor):
        CALLS["n"] += 1
        idx = np.argsort(-scores, kind="stable")[:k]
        return scores[idx], idx.astype(np.int64), table[idx // row_divisor]


def _pyop_kernel(**kw) -> Kernel:
    from onnxruntime_extensions import get_library_path

    return Kernel(
        op="TopKGather",
        setup=_define_pyop,
        library=get_library_path(),
        domain="ai.onnx.contrib",
        name="test pyop",
        **kw,
    )


def _run(manifest):
    sess = ort_sessions.make_session(manifest, "fusion_decoder", "fp32")
    return sess.run(None, _feeds())


def test_without_a_kernel_the_fallback_runs(export_dir):
    assert kernels.kernel_plan(export_dir) == {"TopKGather": kernels.FALLBACK}
    assert kernels.kernels_for(export_dir) == {}
    for got, want in zip(_run(export_dir), _expected(_feeds())):
        np.testing.assert_array_equal(got, want)


def test_a_registered_kernel_runs_the_op(export_dir):
    pytest.importorskip("onnxruntime_extensions")
    kernels.register_kernel(_pyop_kernel())
    assert kernels.kernel_plan(export_dir) == {"TopKGather": "test pyop"}
    before = CALLS["n"]
    out = _run(export_dir)
    assert CALLS["n"] == before + 1
    for got, want in zip(out, _expected(_feeds())):
        np.testing.assert_array_equal(got, want)


def test_kernel_for_another_provider_is_not_used(export_dir):
    pytest.importorskip("onnxruntime_extensions")
    kernels.register_kernel(_pyop_kernel(providers=("CUDAExecutionProvider",)))
    assert kernels.kernel_plan(export_dir, ["CPUExecutionProvider"]) == {"TopKGather": kernels.FALLBACK}


def test_kernel_with_missing_library_falls_back(export_dir):
    kernels.register_kernel(Kernel(op="TopKGather", library="/nonexistent/libsparc_ort.so"))
    assert kernels.kernel_plan(export_dir) == {"TopKGather": kernels.FALLBACK}
    np.testing.assert_array_equal(_run(export_dir)[1], _expected(_feeds())[1])


def test_unknown_op_cannot_be_registered():
    with pytest.raises(KernelError, match="sparc ops are"):
        kernels.register_kernel(Kernel(op="NotAnOp"))


def test_tensorrt_plugin_library_goes_into_provider_options(export_dir):
    kernels.register_kernel(
        Kernel(
            op="TopKGather",
            target="tensorrt",
            plugin="SparcTopKGather",
            providers=("TensorrtExecutionProvider",),
            library=__file__,
        )
    )
    opts = kernels.provider_options_for(export_dir, ["TensorrtExecutionProvider", "CPUExecutionProvider"])
    assert opts == [{"trt_extra_plugin_lib_paths": __file__}, {}]


def test_create_session_plugs_a_kernel_into_an_in_memory_model():
    """No manifest: the factory reads the sparc ops from the model and plugs the kernel in."""
    pytest.importorskip("onnxruntime_extensions")
    kernels.clear_kernels()
    try:
        kernels.register_kernel(_pyop_kernel())
        before = CALLS["n"]
        out = ort_sessions.create_session(_topk_gather_model()).run(None, _feeds())
        assert CALLS["n"] == before + 1
        np.testing.assert_array_equal(out[1], _expected(_feeds())[1])
    finally:
        kernels.clear_kernels()


def test_create_session_leaves_the_callers_model_unrenamed():
    pytest.importorskip("onnxruntime_extensions")
    kernels.clear_kernels()
    try:
        kernels.register_kernel(_pyop_kernel())
        model = _topk_gather_model()
        ort_sessions.create_session(model)
        assert [n.domain for n in model.graph.node] == ["sparc"]
    finally:
        kernels.clear_kernels()


def test_model_ops_lists_the_sparc_ops_a_model_calls():
    assert kernels.model_ops(_topk_gather_model()) == ["TopKGather"]


def test_shared_arena_sessions_use_the_environment_allocator():
    so = ort_sessions.session_options({}, shared_arena=True)
    assert so.get_session_config_entry("session.use_env_allocators") == "1"


def test_shared_arena_is_registered_once_per_process():
    assert ort_sessions.register_shared_cpu_arena() and ort_sessions.register_shared_cpu_arena()


def test_shared_arena_sessions_compute_what_private_arena_sessions_do():
    model, feeds = _topk_gather_model(), _feeds()
    shared = [ort_sessions.create_session(model, shared_arena=True).run(None, feeds) for _ in range(2)]
    private = ort_sessions.create_session(model).run(None, feeds)
    for outs in shared:
        for got, want in zip(outs, private):
            np.testing.assert_array_equal(got, want)


def test_memory_pattern_option_switches_the_sessions_memory_pattern():
    assert ort_sessions.session_options({}, memory_pattern=False).enable_mem_pattern is False
    assert ort_sessions.session_options({}).enable_mem_pattern is True


def test_arena_option_switches_the_sessions_cpu_arena():
    assert ort_sessions.session_options({}, arena=False).enable_cpu_mem_arena is False
    assert ort_sessions.session_options({}).enable_cpu_mem_arena is True


def test_a_shared_arena_without_an_arena_is_refused():
    with pytest.raises(SessionError, match="contradict"):
        ort_sessions.session_options({}, shared_arena=True, arena=False)


def test_sessions_without_memory_pattern_or_arena_compute_what_default_sessions_do():
    model, feeds = _topk_gather_model(), _feeds()
    want = ort_sessions.create_session(model).run(None, feeds)
    for options in (
        {"memory_pattern": False, "shared_arena": True},
        {"memory_pattern": False, "arena": False},
    ):
        session = ort_sessions.create_session(model, **options)
        for _ in range(2):  # ORT lays out a memory pattern from the second run on
            for got, expected in zip(session.run(None, feeds), want):
                np.testing.assert_array_equal(got, expected)
