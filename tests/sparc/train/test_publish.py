import json

import pytest
import torch

from sparc.checkpoint import load_model, read_checkpoint, save_checkpoint
from sparc.config import reduced_config
from sparc.model import build_model
from sparc.train import TrainError
from sparc.train.cli import main
from sparc.train.publish import cast_state_dict, publish
from sparc.train.steplog import StepRecord


def _trained(tmp_path, scale: float = 1.0):
    torch.manual_seed(0)
    cfg = reduced_config("tiny")
    model = build_model(cfg)
    state = {k: (v * scale if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    src = tmp_path / "run.pt"
    save_checkpoint(src, cfg, state, {"origin": "sparc-train", "seed": 0})
    return src, state


def _record(step: int, loss: float, step_s: float) -> StepRecord:
    return StepRecord(
        step=step,
        loss=loss,
        terms={},
        lr=1e-4,
        grad_norm=1.0,
        step_s=step_s,
        frame="f",
        num_gt=1,
        memory="reset",
    )


def test_cast_stores_floats_in_fp16_and_keeps_integer_buffers():
    out = cast_state_dict({"w": torch.randn(3), "n": torch.tensor(7, dtype=torch.int64)}, "fp16")
    assert out["w"].dtype == torch.float16 and out["n"].dtype == torch.int64 and int(out["n"]) == 7


def test_cast_refuses_a_weight_fp16_cannot_hold():
    with pytest.raises(TrainError, match="big.*exceeds FP16"):
        cast_state_dict({"big": torch.tensor([1e6])}, "fp16")


def test_published_checkpoint_loads_with_fp16_rounded_weights(tmp_path):
    src, state = _trained(tmp_path)
    dst = publish(src, tmp_path / "pub.safetensors", log_records=[_record(1, 2.0, 3.0)])
    model = load_model(dst)
    for name, value in model.state_dict().items():
        if value.is_floating_point():
            torch.testing.assert_close(value, state[name].half().float(), rtol=0, atol=0, msg=name)


def test_published_meta_sums_step_times_over_sessions(tmp_path):
    src, _ = _trained(tmp_path)
    records = [_record(1, 3.0, 2.5), _record(2, 2.0, 4.0)]
    evaluation = {"split": "val", "frames": 4, "scorer": "x", "NDS": 0.5, "mAP": 0.4, "per_class_AP": {}}
    dst = publish(src, tmp_path / "pub.safetensors", log_records=records, evaluation=evaluation, command="c")
    training = read_checkpoint(dst)[2]["training"]
    assert training["compute_s"] == 6.5 and training["val"]["NDS"] == 0.5 and training["last_loss"] == 2.0


def test_publish_refuses_a_name_that_is_not_safetensors(tmp_path):
    src, _ = _trained(tmp_path)
    with pytest.raises(TrainError, match="safetensors"):
        publish(src, tmp_path / "pub.pt")


def test_publish_refuses_a_diverged_run(tmp_path):
    src, _ = _trained(tmp_path)
    with pytest.raises(TrainError, match="diverged"):
        publish(src, tmp_path / "pub.safetensors", log_records=[_record(1, float("nan"), 1.0)])


def test_resume_of_a_finished_run_publishes_the_scored_checkpoint(recording, tmp_path, capsys):
    out, dst = tmp_path / "cli.pt", tmp_path / "pub.safetensors"
    common = ["--data", str(recording), "--split", "synthetic_val", "--out", str(out), "--reduced"]
    common += ["--steps", "1", "--threads", "1", "--no-progress"]
    assert main(common) == 0
    rc = main(common + ["--val-split", "synthetic_val", "--resume", "--publish", str(dst)])
    assert rc == 0 and f"published {dst}" in capsys.readouterr().out
    meta = read_checkpoint(dst)[2]
    scored = json.loads((tmp_path / "pub.safetensors.eval" / "metrics.json").read_text())
    assert meta["training"]["val"]["NDS"] == scored["NDS"] and meta["storage_dtype"] == "fp16"


def test_publish_after_training_batchnorm_reestimates_its_statistics(recording, tmp_path):
    out, dst = tmp_path / "bn.pt", tmp_path / "bn.safetensors"
    common = ["--data", str(recording), "--split", "synthetic_val", "--out", str(out), "--reduced"]
    common += ["--steps", "1", "--threads", "1", "--no-progress", "--train-bn", "--bn-reestimate-frames", "2"]
    assert main(common + ["--publish", str(dst)]) == 0
    meta = read_checkpoint(dst)[2]
    assert meta["batchnorm_reestimated"]["frames"] == 2
    trained, published = read_checkpoint(out)[1], read_checkpoint(dst)[1]
    stats = [k for k in trained if k.startswith("camera.backbone") and k.endswith("running_mean")]
    assert stats and any(not torch.allclose(trained[k], published[k].float(), atol=1e-3) for k in stats)
