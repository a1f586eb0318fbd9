import json

import pytest
import torch

from sparc.checkpoint import read_checkpoint, save_checkpoint
from sparc.config import reduced_config
from sparc.train import TrainError
from sparc.train.cli import main
from sparc.train.trainer import Trainer, lr_factor, warn_if_emulated_bf16

from .conftest import fast_config


def _weights(trainer):
    return {k: v.detach().clone() for k, v in trainer.model.state_dict().items()}


def _assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


def test_same_seed_gives_the_same_weights(recording, tmp_path):
    runs = []
    for name in ("a", "b"):
        t = Trainer(fast_config(recording, tmp_path / f"{name}.pt", steps=2))
        t.run()
        runs.append(_weights(t))
    _assert_same(*runs)


def test_resume_equals_an_uninterrupted_run(recording, tmp_path):
    full = Trainer(fast_config(recording, tmp_path / "full.pt", steps=3))
    full.run()
    tc = fast_config(recording, tmp_path / "part.pt", steps=3, checkpoint_every=2)
    Trainer(tc).run(until=2)  # interrupted after the checkpoint at step 2
    resumed = Trainer(tc)
    resumed.resume()
    assert resumed.step == 2
    resumed.run()
    _assert_same(_weights(full), _weights(resumed))
    steps = [json.loads(line)["step"] for line in open(tc.log_path)]
    assert steps == [1, 2, 3]
    cfg, state, meta = read_checkpoint(tc.out)
    assert meta["trained_steps"] == 3 and cfg.num_cams == 2


def test_resume_accepts_a_state_from_before_a_defaulted_config_field(recording, tmp_path):
    import dataclasses

    from sparc.config import SpaRCConfig

    tc = fast_config(recording, tmp_path / "old.pt", steps=2, checkpoint_every=1)
    Trainer(tc).run(until=1)
    state = torch.load(tc.state_path, weights_only=True)
    saved = json.loads(state["model_config"])
    defaults = {
        f.name: f.default for f in dataclasses.fields(SpaRCConfig) if f.default is not dataclasses.MISSING
    }
    dropped = next(k for k, v in saved.items() if k in defaults and v == defaults[k])
    del saved[dropped]  # as written by a version without the field
    state["model_config"] = json.dumps(saved, sort_keys=True)
    torch.save(state, tc.state_path)
    resumed = Trainer(tc)
    resumed.resume()
    assert resumed.step == 1


def test_lr_warms_up_linearly_then_decays_by_cosine(recording, tmp_path):
    tc = fast_config(
        recording, tmp_path / "x.pt", steps=110, warmup_steps=10, warmup_ratio=0.5, min_lr_ratio=0.0
    )
    assert lr_factor(0, tc) == 0.5 and lr_factor(5, tc) == 0.75 and lr_factor(10, tc) == 1.0
    assert abs(lr_factor(60, tc) - 0.5) < 1e-12 and lr_factor(110, tc) == 0.0


def test_nan_loss_stops_naming_step_and_term_and_keeps_the_checkpoint(recording, tmp_path):
    tc = fast_config(recording, tmp_path / "n.pt", steps=4, checkpoint_every=1)
    t = Trainer(tc)
    t.run(until=1)
    before = (tmp_path / "n.pt").read_bytes()
    with torch.no_grad():
        t.model.decoder.head.cls_branches[0][-1].bias.fill_(float("nan"))
    with pytest.raises(TrainError, match=r"step 2: loss term l0\.cls is nan"):
        t.run()
    assert (tmp_path / "n.pt").read_bytes() == before


def test_recording_without_annotations_is_refused(recording, tmp_path):
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(recording, bare)
    (bare / "v1.0-mini" / "sample_annotation.json").write_text("[]")
    with pytest.raises(TrainError, match="no annotated boxes"):
        Trainer(fast_config(bare, tmp_path / "x.pt"))


def test_unknown_split_is_refused(recording, tmp_path):
    with pytest.raises(TrainError, match="unknown split 'nope'"):
        Trainer(fast_config(recording, tmp_path / "x.pt", split="nope"))


def test_init_checkpoint_of_another_variant_is_refused(recording, tmp_path):
    path = save_checkpoint(tmp_path / "small.pt", reduced_config("small"), {})
    with pytest.raises(TrainError, match="is a 'small' checkpoint but this run trains 'tiny'"):
        Trainer(fast_config(recording, tmp_path / "x.pt", init=str(path)))


def test_cli_reports_bad_input_as_an_error(recording, tmp_path, capsys):
    rc = main(
        [
            "--data",
            str(recording),
            "--split",
            "nope",
            "--out",
            str(tmp_path / "x.pt"),
            "--reduced",
            "--no-progress",
        ]
    )
    assert rc == 2 and "unknown split 'nope'" in capsys.readouterr().err


def test_cli_trains_checkpoints_and_scores_the_val_split(recording, tmp_path, capsys):
    out = tmp_path / "cli.pt"
    rc = main(
        [
            "--data",
            str(recording),
            "--split",
            "synthetic_val",
            "--val-split",
            "synthetic_val",
            "--out",
            str(out),
            "--reduced",
            "--steps",
            "1",
            "--threads",
            "1",
            "--no-progress",
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0 and "trained 1 steps" in text and "nuscenes-devkit DetectionEval" in text
    metrics = json.loads((tmp_path / "cli.pt.eval" / "metrics.json").read_text())
    assert 0.0 <= metrics["NDS"] <= 1.0 and metrics["frames"] == 3
    assert (tmp_path / "cli.pt.log.jsonl.png").stat().st_size > 0
    assert read_checkpoint(out)[2]["trained_steps"] == 1


def test_resume_ignores_config_fields_that_only_set_initial_weights(recording, tmp_path):
    tc = fast_config(recording, tmp_path / "a.pt", steps=2, checkpoint_every=1)
    Trainer(tc).run(until=1)
    state = torch.load(tc.state_path, weights_only=True)
    saved = json.loads(state["model_config"])
    saved["rar_alpha_init"] = 1.0  # as written before the default became r_max / 2
    state["model_config"] = json.dumps(saved, sort_keys=True)
    torch.save(state, tc.state_path)
    resumed = Trainer(tc)
    resumed.resume()
    assert resumed.step == 1
    saved["num_queries"] += 1  # an architecture field still has to agree
    state["model_config"] = json.dumps(saved, sort_keys=True)
    torch.save(state, tc.state_path)
    with pytest.raises(TrainError, match="another model config"):
        Trainer(tc).resume()


def _cpu_bf16(monkeypatch, native: bool):
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: native, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)


def test_bf16_on_a_cpu_without_native_bf16_warns(recording, tmp_path, monkeypatch, caplog):
    _cpu_bf16(monkeypatch, native=False)
    assert warn_if_emulated_bf16(fast_config(recording, tmp_path / "b.pt", precision="bf16"))
    assert "use --precision fp32" in caplog.text


def test_bf16_on_a_cpu_with_native_bf16_does_not_warn(recording, tmp_path, monkeypatch):
    _cpu_bf16(monkeypatch, native=True)
    assert not warn_if_emulated_bf16(fast_config(recording, tmp_path / "b.pt", precision="bf16"))


def test_fp32_never_warns_about_bf16(recording, tmp_path, monkeypatch):
    _cpu_bf16(monkeypatch, native=False)
    assert not warn_if_emulated_bf16(fast_config(recording, tmp_path / "f.pt", precision="fp32"))


def _alphas(trainer):
    return [
        float(m.alpha.detach())
        for m in trainer.model.modules()
        if type(m).__name__ == "RangeAdaptiveRadarAttention"
    ]


def test_rar_alpha_trains_in_its_own_group_at_a_higher_lr_without_weight_decay(recording, tmp_path):
    t = Trainer(fast_config(recording, tmp_path / "a.pt", rar_alpha_lr_mult=50.0))
    group = t.optimizer.param_groups[-1]
    assert len(group["params"]) == len(_alphas(t)) == 2
    assert group["weight_decay"] == 0.0 and group["initial_lr"] == t.tc.lr * 50.0
    rest = {id(p) for g in t.optimizer.param_groups[:-1] for p in g["params"]}
    assert not rest & {id(p) for p in group["params"]}


def test_rar_alpha_moves_with_its_group_and_stays_put_without(recording, tmp_path):
    moved = {}
    for mult in (None, 50.0):
        t = Trainer(fast_config(recording, tmp_path / f"m{mult}.pt", steps=1, rar_alpha_lr_mult=mult))
        before = _alphas(t)
        t.run()
        moved[mult] = max(abs(a - b) for a, b in zip(_alphas(t), before))
    assert moved[50.0] > 10 * moved[None]


def test_resume_with_two_streams_equals_an_uninterrupted_run(recording, tmp_path):
    full = Trainer(fast_config(recording, tmp_path / "f2.pt", steps=2, streams=2))
    full.run()
    tc = fast_config(recording, tmp_path / "p2.pt", steps=2, streams=2, checkpoint_every=1)
    Trainer(tc).run(until=1)
    resumed = Trainer(tc)
    resumed.resume()
    resumed.run()
    _assert_same(_weights(full), _weights(resumed))
    assert len(resumed.memories) == 2 and " | " in resumed.records[-1].frame


def test_resume_refuses_another_stream_count(recording, tmp_path):
    tc = fast_config(recording, tmp_path / "s.pt", steps=2, checkpoint_every=1)
    Trainer(tc).run(until=1)
    other = Trainer(fast_config(recording, tmp_path / "s.pt", steps=2, checkpoint_every=1, streams=2))
    with pytest.raises(TrainError, match="stream"):
        other.resume()


def test_rar_offset_projections_train_in_their_own_group(recording, tmp_path):
    tc = fast_config(
        recording, tmp_path / "o.pt", model_overrides={"rar_offsets": True}, rar_offsets_lr_mult=7.0
    )
    trainer = Trainer(tc)
    offsets = {id(p) for n, p in trainer.model.named_parameters() if ".offset_proj." in n}
    group = next(g for g in trainer.optimizer.param_groups if {id(p) for p in g["params"]} == offsets)
    assert offsets and group["initial_lr"] == tc.lr * 7.0
