"""The sampling benchmark times what the decoder computes: its BilinearBagSum runners (ONNX Runtime,
OpenVINO with and without the native kernel) give the reference."""

import numpy as np
import pytest
import torch

from sparc.benchmarks import bag_sum_kernels as bench
from sparc.ops import bilinear_bag_sum
from sparc.runtime.engine.backends.native import build


def _assert_each_levels_reference(got, feeds):
    """`got`: one output list per level, as the runners return them."""
    t = {k: torch.from_numpy(v) for k, v in feeds.items()}
    first = 0
    for (h, w), out in zip(bench.LEVELS, got):
        want = bilinear_bag_sum(t["table"], t["uv"], t["view"], t["weights"], first, h, w, bench.CAMS)
        np.testing.assert_allclose(out[0], want.numpy(), rtol=1e-4, atol=1e-4)
        first += bench.CAMS * h * w


def test_the_bilinear_runner_gives_each_levels_reference_samples():
    feeds = bench.bilinear_feeds()
    _assert_each_levels_reference(bench.bilinear_runner(threads=2)(feeds), feeds)


@pytest.mark.parametrize("native", [True, False], ids=["native", "corners"])
def test_the_openvino_bilinear_runner_gives_each_levels_reference_samples(native):
    pytest.importorskip("openvino", reason="the openvino extra is not installed")
    if native and not build().ok:
        pytest.skip(f"the native kernels cannot be built here: {build().reason}")
    feeds = bench.bilinear_feeds()
    _assert_each_levels_reference(bench.openvino_bilinear_runner(2, native)(feeds), feeds)
