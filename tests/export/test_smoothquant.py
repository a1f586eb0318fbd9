"""SmoothQuant-style migration (sparc.export.smoothquant): same product, only outlier MatMuls moved."""

import numpy as np
import onnxruntime as ort

from sparc.export import smoothquant as S
from tests.export.test_calibration import _feeds, _matmul_graph


def _run(model, feed):
    s = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return s.run(None, feed)[0]


def _outlier_feeds():
    feeds = _feeds()
    for f in feeds:
        f["x"][:, 3] *= 50.0  # one channel 50x the others
    return feeds


def test_migration_keeps_the_product():
    model, feeds = _matmul_graph(), _outlier_feeds()
    smoothed, records = S.smooth_outliers(model, {}, lambda: iter(feeds))
    assert [r["matmul"] for r in records] == ["mm"] and records[0]["alpha"] == S.ALPHA
    np.testing.assert_allclose(_run(smoothed, feeds[0]), _run(model, feeds[0]), rtol=1e-5, atol=1e-4)


def test_migration_narrows_the_activation_range():
    model, feeds = _matmul_graph(), _outlier_feeds()
    smoothed, records = S.smooth_outliers(model, {}, lambda: iter(feeds))
    before = S.channel_absmax(model, ["x"], iter(feeds))["x"]
    x = f"x__smooth_{records[0]['matmul']}"
    after = S.channel_absmax(smoothed, [x], iter(feeds))[x]
    assert after.max() / np.median(after) < before.max() / np.median(before)


def test_no_outlier_channels_no_migration():
    model, feeds = _matmul_graph(), _feeds()
    smoothed, records = S.smooth_outliers(model, {}, lambda: iter(feeds))
    assert records == [] and smoothed is model


def test_kept_fp32_matmuls_are_not_migrated():
    model, feeds = _matmul_graph(), _outlier_feeds()
    assert S.smooth_outliers(model, {"mm": "kept"}, lambda: iter(feeds))[1] == []
