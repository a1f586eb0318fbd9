"""GraphSession's ONNX Runtime set-up: the memory options the runtime's sessions run with."""

from __future__ import annotations

from sparc.runtime.engine.backends.ort_sessions import MEMORY_PATTERN, GraphSession
from sparc.runtime.engine.execution import CPU
from sparc.runtime.engine.manifest import Manifest


def _session(export_dir) -> GraphSession:
    return GraphSession(Manifest.load(export_dir), "fusion_decoder", "fp32", [CPU], intra_threads=1)


def test_cpu_graph_sessions_run_with_the_declared_memory_pattern(dummy_export):
    options = _session(dummy_export).session.get_session_options()
    assert options.enable_mem_pattern is MEMORY_PATTERN


def test_cpu_graph_sessions_share_the_environment_arena(dummy_export):
    options = _session(dummy_export).session.get_session_options()
    assert options.get_session_config_entry("session.use_env_allocators") == "1"


def test_cpu_graph_sessions_flush_subnormals_to_zero(dummy_export):
    options = _session(dummy_export).session.get_session_options()
    assert options.get_session_config_entry("session.set_denormal_as_zero") == "1"
