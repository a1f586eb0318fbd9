"""The native kernels' build: keyed by OpenVINO, CPU and sources; without tools or after a failed build
the status says why and nothing raises; a failed build is not retried until forced; the mode switch; and
OpenVINO's sparc ops report which implementation they got."""

from __future__ import annotations

import importlib
import subprocess

import pytest

from sparc.runtime.engine.backends import native

nb = importlib.import_module(
    "sparc.runtime.engine.backends.native.build"
)  # the module (the package exports build())

openvino = pytest.importorskip("openvino", reason="the openvino extra is not installed")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A private kernel cache and a fresh per-process answer."""
    monkeypatch.setenv(nb.CACHE_ENV, str(tmp_path))
    monkeypatch.delenv(native.MODE_ENV, raising=False)
    native.forget()
    yield tmp_path
    native.forget()


def test_the_cache_key_changes_with_the_cpu_flags_and_the_sources(monkeypatch):
    key = nb.cache_key("2026.5.1-23908-abc")
    monkeypatch.setattr(nb, "cpu_flags", lambda: ("avx", "avx2", "avx512f"))
    other_cpu = nb.cache_key("2026.5.1-23908-abc")
    monkeypatch.setattr(nb, "source_hash", lambda: "0" * 12)
    assert len({key, other_cpu, nb.cache_key("2026.5.1-23908-abc")}) == 3
    assert key.startswith("ov2026.5.1-")


def test_without_cmake_the_status_says_what_to_install_and_nothing_raises(cache, monkeypatch):
    monkeypatch.setattr(nb.shutil, "which", lambda name: None)
    status = nb.build()
    assert not status.ok and "no cmake" in status.reason and "sparc-build-kernels" in status.reason


def test_a_failed_build_is_not_retried_until_forced(cache, monkeypatch):
    calls = []

    def failing(out, log):
        calls.append(out)
        raise subprocess.CalledProcessError(2, ["cmake"])

    monkeypatch.setattr(nb, "_compile", failing)
    first, again, forced = nb.build(), nb.build(), nb.build(force=True)
    assert len(calls) == 2  # the first and the forced build, not the second
    assert "the build failed" in first.reason and "failed before" in again.reason
    assert not forced.ok


def test_mode_off_gives_the_fallback_and_a_bad_mode_raises(cache, monkeypatch):
    monkeypatch.setenv(native.MODE_ENV, "off")
    assert native.openvino_kernels().reason == f"{native.MODE_ENV}=off"
    monkeypatch.setenv(native.MODE_ENV, "sometimes")
    with pytest.raises(native.NativeError, match="build"):
        native.openvino_kernels()


def test_load_mode_never_builds(cache, monkeypatch):
    monkeypatch.setenv(native.MODE_ENV, "load")
    monkeypatch.setattr(nb, "_compile", lambda out, log: pytest.fail("load mode built the kernels"))
    status = native.openvino_kernels()
    assert not status.ok and "sparc-build-kernels" in status.reason


def test_openvino_reports_the_fallback_and_why(cache, monkeypatch):
    from sparc.runtime.engine.backends.openvino_graph import add_sparc_ops

    monkeypatch.setenv(native.MODE_ENV, "off")
    ran = add_sparc_ops(openvino.Core())
    assert ran == f"EmbeddingBagPackedSum (fallback: {native.MODE_ENV}=off)"


def test_openvino_reports_the_native_kernel_when_it_is_built(monkeypatch):
    from sparc.runtime.engine.backends.openvino_graph import add_sparc_ops

    monkeypatch.delenv(native.MODE_ENV, raising=False)
    native.forget()
    status = nb.build()  # the per-user cache: built once per machine, shared with the kernel tests
    if not status.ok:
        pytest.skip(f"the native kernels cannot be built here: {status.reason}")
    assert add_sparc_ops(openvino.Core()).startswith(f"native kernel ({nb.LIBRARY}")
