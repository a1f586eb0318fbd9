"""The sampling benchmark times what the decoder computes: its BilinearBagSum runner gives the reference."""

import numpy as np
import torch

from sparc.benchmarks import bag_sum_kernels as bench
from sparc.ops import bilinear_bag_sum


def test_the_bilinear_runner_gives_each_levels_reference_samples():
    feeds = bench.bilinear_feeds()
    got = bench.bilinear_runner(threads=2)(feeds)  # one output list per level
    t = {k: torch.from_numpy(v) for k, v in feeds.items()}
    first = 0
    for (h, w), out in zip(bench.LEVELS, got):
        want = bilinear_bag_sum(t["table"], t["uv"], t["view"], t["weights"], first, h, w, bench.CAMS)
        np.testing.assert_allclose(out[0], want.numpy(), rtol=1e-4, atol=1e-4)
        first += bench.CAMS * h * w
