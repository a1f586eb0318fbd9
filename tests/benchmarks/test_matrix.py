"""Which configurations sparc-bench measures."""

from __future__ import annotations

import pytest

from sparc.benchmarks.coordinator import rotated
from sparc.benchmarks.matrix import MatrixError, build_matrix

SCHEDULES = ["sequential", "concurrent", "pipelined"]


def test_default_matrix_ort_fp32_and_best_every_schedule_other_rungs_and_torch_first():
    backends = ["ort", "openvino", "torch-eager", "torch-bf16"]
    got = [c.short for c in build_matrix(["tiny"], backends, ["fp32", "fp16", "bf16", "best"], SCHEDULES)]
    assert got == [
        "ort fp32 sequential",
        "ort fp32 concurrent",
        "ort fp32 pipelined",
        "ort fp16 sequential",
        "ort best sequential",
        "ort best concurrent",
        "ort best pipelined",
        "openvino fp32 sequential",
        "openvino bf16 sequential",
        "openvino best sequential",
        "openvino best concurrent",
        "openvino best pipelined",
        "torch-eager fp32 sequential",
        "torch-bf16 bf16 sequential",
    ]


def test_full_matrix_crosses_everything():
    got = build_matrix(["tiny", "small"], ["ort", "torch-eager"], ["fp32", "fp16"], SCHEDULES, full=True)
    assert len(got) == 2 * (2 * 3 + 3)
    assert len({c.label for c in got}) == len(got)


def test_cuda_only_backend_is_refused_on_the_cpu():
    with pytest.raises(MatrixError, match="torch-fp16"):
        build_matrix(["tiny"], ["torch-fp16"], ["fp32"], SCHEDULES, device="cpu")


def test_rotation_starts_each_repeat_with_the_next_configuration():
    assert [rotated(["a", "b", "c"], r) for r in range(4)] == [
        ["a", "b", "c"],
        ["b", "c", "a"],
        ["c", "a", "b"],
        ["a", "b", "c"],
    ]


def test_torch_compile_bf16_is_left_out_where_bf16_is_emulated_unless_asked():
    from sparc.benchmarks.matrix import emulated

    configs = build_matrix(["tiny"], ["torch-compile", "torch-compile-bf16"], ["fp32"], SCHEDULES)
    skipped = emulated(configs, native=(), asked=[])
    assert list(skipped) == ["tiny torch-compile-bf16 bf16 sequential"]
    assert "emulated" in skipped["tiny torch-compile-bf16 bf16 sequential"]
    assert emulated(configs, native=("bf16", "int8"), asked=[]) == {}
    assert emulated(configs, native=(), asked=["torch-compile-bf16"]) == {}


def test_torch_bf16_eager_is_left_out_where_bf16_is_emulated_unless_asked():
    from sparc.benchmarks.matrix import emulated

    configs = build_matrix(["tiny"], ["torch-eager", "torch-bf16"], ["fp32"], SCHEDULES)
    assert list(emulated(configs, native=(), asked=[])) == ["tiny torch-bf16 bf16 sequential"]
    assert emulated(configs, native=(), asked=["torch-bf16"]) == {}
