"""The validation chains run graph by graph and carry the decoder's memory; the ONNX Runtime runner can
hold one graph's session at a time."""

import gc
import weakref

import numpy as np
import onnx
from onnx import TensorProto, helper

from sparc.config import get_config
from sparc.export.chains import ort_runner, run_chain, run_isolated
from sparc.spec import GRAPH_NAMES, graph_specs
from sparc.synth.frames import synthetic_frames

DECODER = GRAPH_NAMES[-1]


def _fake_runner(cfg, calls: list):
    """A Runner that records (graph, feeds) and returns every output filled with the call's number."""
    specs = graph_specs(cfg, "fp32")

    def run(graph, feeds):
        calls.append((graph, feeds))
        n = float(len(calls))
        return {t.name: np.full(t.shape, n, dtype=t.dtype) for t in specs[graph].outputs}

    return run


def test_run_chain_runs_every_frame_through_one_graph_before_the_next():
    cfg, calls = get_config("tiny"), []
    run_chain(_fake_runner(cfg, calls), cfg, "fp32", synthetic_frames(cfg, num_frames=2, seed=0))
    assert [g for g, _ in calls] == [g for g in GRAPH_NAMES for _ in range(2)]


def test_run_chain_carries_the_decoders_memory_from_frame_to_frame():
    cfg, calls = get_config("tiny"), []
    run_chain(_fake_runner(cfg, calls), cfg, "fp32", synthetic_frames(cfg, num_frames=2, seed=0))
    dec = graph_specs(cfg, "fp32")[DECODER]
    first, second = [feeds for g, feeds in calls if g == DECODER]
    first_call = next(i for i, (g, _) in enumerate(calls) if g == DECODER) + 1
    for s_in, _ in dec.state_pairs():
        assert not np.any(first[s_in] == first_call)  # frame 0: the initial state
        assert np.all(second[s_in] == first_call)  # frame 1: what frame 0's decoder returned


def test_run_isolated_feeds_each_graph_the_reference_chains_memory():
    cfg, calls = get_config("tiny"), []
    frames = synthetic_frames(cfg, num_frames=2, seed=0)
    ref = run_chain(_fake_runner(cfg, []), cfg, "fp32", frames)
    run_isolated(_fake_runner(cfg, calls), cfg, "fp32", frames, ref)
    dec = graph_specs(cfg, "fp32")[DECODER]
    second = [feeds for g, feeds in calls if g == DECODER][1]
    for s_in, s_out in dec.state_pairs():
        np.testing.assert_array_equal(second[s_in], ref[0][s_out])


def _identity(path) -> str:
    graph = helper.make_graph(
        [helper.make_node("Identity", ["x"], ["y"])],
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [2])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [2])],
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), path)
    return str(path)


def _spied_sessions(monkeypatch) -> list:
    """weakrefs to every session the runtime's factory makes from here on."""
    from sparc.runtime.engine.backends import ort_sessions

    made, real = [], ort_sessions.create_session

    def spy(*a, **k):
        s = real(*a, **k)
        made.append(weakref.ref(s))
        return s

    monkeypatch.setattr(ort_sessions, "create_session", spy)
    return made


def test_one_at_a_time_runner_ends_the_previous_graphs_session(tmp_path, monkeypatch):
    made = _spied_sessions(monkeypatch)
    paths = {g: _identity(tmp_path / f"{g}.onnx") for g in ("a", "b")}
    run = ort_runner(paths, one_at_a_time=True)
    x = {"x": np.ones(2, np.float32)}
    run("a", x)
    run("b", x)
    gc.collect()
    assert len(made) == 2 and made[0]() is None and made[1]() is not None


def test_default_runner_keeps_each_graphs_session(tmp_path, monkeypatch):
    made = _spied_sessions(monkeypatch)
    paths = {g: _identity(tmp_path / f"{g}.onnx") for g in ("a", "b")}
    run = ort_runner(paths)
    x = {"x": np.ones(2, np.float32)}
    for g in ("a", "b", "a", "b"):
        np.testing.assert_array_equal(run(g, x)["y"], x["x"])
    gc.collect()
    assert len(made) == 2 and all(r() is not None for r in made)
