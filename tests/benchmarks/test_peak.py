"""The peaks a graph's floor divides by (sparc.benchmarks.peak): MatMul and 3x3 Conv, mixed by FLOPs."""

from __future__ import annotations

import pytest

from sparc.benchmarks import flops
from sparc.benchmarks.peak import conv_flops, conv_model, effective_peak


def test_effective_peak_is_flops_over_each_parts_time_at_its_own_peak():
    # 300 GFLOP of Conv at 300 GFLOP/s (1 s) + 100 of MatMul at 100 GFLOP/s (1 s): 400 in 2 s
    assert effective_peak(100.0, 300.0, 400, 300) == pytest.approx(200.0)


def test_without_a_conv_peak_or_conv_flops_the_matmul_peak_stands():
    assert effective_peak(100.0, None, 400, 300) == 100.0
    assert effective_peak(100.0, 300.0, 400, 0) == 100.0


@pytest.mark.parametrize("precision", ["fp32", "int8"])
def test_the_flop_counter_counts_the_conv_model_as_conv_flops(precision):
    cost = flops.count(conv_model(precision))
    assert cost.by_op == {"Conv": conv_flops()}


def test_the_conv_peak_is_the_best_shape_and_lists_every_shape():
    from sparc.benchmarks.peak import best_conv_peak

    rates = {(64, 8, 8): 50.0, (32, 16, 16): 80.0}
    got = best_conv_peak(lambda shape, **kw: rates[shape], shapes=tuple(rates))
    assert (got["gflops"], got["n"]) == (80.0, 32)
    assert got["by_size"] == {"64x8x8": 50.0, "32x16x16": 80.0}


def test_a_peak_times_on_until_its_minimum_time_has_passed():
    import time

    from sparc.benchmarks.peak import _best_seconds

    calls = []
    _best_seconds(lambda: calls.append(time.sleep(0.01)), repeats=1, min_seconds=0.1)
    assert len(calls) >= 1 + 9  # the untimed run and ~10 runs of 10 ms
