"""The benchmark worker's peak op: what another worker of the run measured is not measured again."""

from __future__ import annotations

from sparc.benchmarks import peak as pk
from sparc.benchmarks.worker import _cpu_peaks


def test_a_peak_another_worker_measured_is_skipped(monkeypatch):
    calls = []
    monkeypatch.setattr(pk, "ort_matmul_peak", lambda **kw: calls.append("MatMul") or 1.0)
    monkeypatch.setattr(pk, "ort_conv_peak", lambda **kw: calls.append("Conv") or 2.0)
    known = {("onnxruntime", "fp32", "cpu", "MatMul")}
    matmul, conv = _cpu_peaks("onnxruntime", "fp32", 1, known)
    assert matmul is None and set(calls) == {"Conv"}
    assert (conv["op"], conv["gflops"]) == ("Conv", 2.0)


def test_a_precision_without_exported_convs_has_no_conv_peak(monkeypatch):
    monkeypatch.setattr(pk, "ort_matmul_peak", lambda **kw: 1.0)
    matmul, conv = _cpu_peaks("onnxruntime", "fp16", 1, set())
    assert matmul["op"] == "MatMul" and matmul["precision"] == "fp16" and conv is None
