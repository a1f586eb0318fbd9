"""sparc-bench's cached inputs (sparc.benchmarks.prepare): the generated recording's style."""

from __future__ import annotations

import pytest

import sparc.synth
from sparc.benchmarks import prepare


@pytest.fixture
def made(monkeypatch) -> list[dict]:
    calls: list[dict] = []

    def fake(root, **kw):
        root.mkdir(parents=True)
        calls.append(kw)

    monkeypatch.setattr(sparc.synth, "make_recording", fake)
    return calls


def test_a_textured_recording_is_generated_as_the_training_data_looks(tmp_path, made):
    prepare.ensure_recording(tmp_path, scenes=1, frames=3, seed=4242, log=lambda _: None, style="textured")
    assert (made[0]["style"], made[0]["layout"], made[0]["seed"]) == ("textured", "random", 4242)


def test_flat_and_textured_recordings_are_cached_apart(tmp_path, made):
    roots = {
        prepare.ensure_recording(tmp_path, 1, 3, log=lambda _: None, style=s) for s in ("flat", "textured")
    }
    assert len(roots) == 2 and [c["style"] for c in made] == ["flat", "textured"]


def test_a_cached_recording_is_not_generated_again(tmp_path, made):
    for _ in range(2):
        prepare.ensure_recording(tmp_path, 1, 3, log=lambda _: None, style="textured")
    assert len(made) == 1
