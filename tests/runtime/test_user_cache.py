"""The per-user cache (`runtime/user_cache.py`): which variable places a cache, and the JSON cache's
round trip, versions, corrupt and unwritable files."""

from __future__ import annotations

import json
import logging

import pytest

from sparc.runtime import user_cache as uc

OWN_ENV = "SPARC_TEST_OWN_CACHE"  # a cache's own override, as each cache declares one


@pytest.fixture
def clean_env(monkeypatch, tmp_path):
    """No cache variable set and a home folder of its own."""
    for name in (OWN_ENV, uc.CACHE_DIR_ENV, uc.XDG_CACHE_ENV):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    return monkeypatch


def test_without_variables_a_cache_lives_under_home_dot_cache_sparc(clean_env, tmp_path):
    assert uc.user_cache_path("kernels", env=OWN_ENV) == tmp_path / "home" / ".cache" / "sparc" / "kernels"


def test_xdg_cache_home_moves_the_user_cache_root(clean_env, tmp_path):
    clean_env.setenv(uc.XDG_CACHE_ENV, str(tmp_path / "xdg"))
    assert uc.user_cache_path("timings.json") == tmp_path / "xdg" / "sparc" / "timings.json"


def test_sparc_cache_dir_wins_over_xdg_cache_home(clean_env, tmp_path):
    clean_env.setenv(uc.XDG_CACHE_ENV, str(tmp_path / "xdg"))
    clean_env.setenv(uc.CACHE_DIR_ENV, str(tmp_path / "mine"))
    assert uc.user_cache_path("timings.json") == tmp_path / "mine" / "timings.json"


def test_a_cache_s_own_variable_wins_over_the_folder(clean_env, tmp_path):
    clean_env.setenv(uc.CACHE_DIR_ENV, str(tmp_path / "mine"))
    clean_env.setenv(OWN_ENV, str(tmp_path / "elsewhere.json"))
    assert uc.user_cache_path("timings.json", env=OWN_ENV) == tmp_path / "elsewhere.json"


def test_an_entry_survives_into_a_new_instance_with_its_stored_time(tmp_path):
    uc.JsonCache(tmp_path / "sub" / "c.json", version=1).put("k", {"ms": 2.5})
    got = uc.JsonCache(tmp_path / "sub" / "c.json", version=1).get("k")
    assert got["ms"] == 2.5 and uc.STORED_AT in got


def test_another_version_does_not_read_an_entry_and_keeps_it_in_the_file(tmp_path):
    path = tmp_path / "c.json"
    uc.JsonCache(path, version=1).put("k", {"ms": 1.0})
    newer = uc.JsonCache(path, version=2)
    newer.put("other", {"ms": 3.0})
    assert newer.get("k") is None
    assert uc.JsonCache(path, version=1).get("k")["ms"] == 1.0


def test_a_corrupt_file_warns_naming_it_and_starts_empty(tmp_path, caplog):
    path = tmp_path / "c.json"
    path.write_text('{"v1 | k": {"ms": 1.0')  # cut short
    with caplog.at_level(logging.WARNING, logger=uc.__name__):
        cache = uc.JsonCache(path, version=1)
    assert cache.get("k") is None
    assert any(str(path) in r.getMessage() and "starting empty" in r.getMessage() for r in caplog.records)


def test_a_put_after_a_corrupt_file_replaces_it_with_valid_json(tmp_path):
    path = tmp_path / "c.json"
    path.write_text("[1, 2]")  # JSON, but not an object
    uc.JsonCache(path, version=1).put("k", {"ms": 1.0})
    assert list(json.loads(path.read_text())) == ["v1 | k"]


def test_an_unwritable_file_keeps_the_entry_in_this_process_only(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    cache = uc.JsonCache(blocker / "c.json", version=1)
    cache.put("k", {"ms": 1.0})  # mkdir fails: ignored
    assert cache.get("k")["ms"] == 1.0
    assert uc.JsonCache(blocker / "c.json", version=1).get("k") is None
