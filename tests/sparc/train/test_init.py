"""--init: weights from a checkpoint of the same architecture, or one without an additive switch."""

import pytest
import torch

from sparc.checkpoint import save_checkpoint
from sparc.config import reduced_config
from sparc.model import SpaRC
from sparc.train import TrainError
from sparc.train.init import load_init, read_init


def _saved(tmp_path, **changes):
    cfg = reduced_config("tiny", **changes)
    torch.manual_seed(0)
    model = SpaRC(cfg)
    return save_checkpoint(tmp_path / "ck.pt", cfg, model.state_dict()), model


def test_init_without_offsets_starts_a_run_with_them_at_zero(tmp_path):
    path, trained = _saved(tmp_path)
    model = SpaRC(reduced_config("tiny", rar_offsets=True))
    load_init(model, read_init(str(path), model.cfg))
    state = model.state_dict()
    for k, v in trained.state_dict().items():
        assert torch.equal(state[k], v), k
    added = [k for k in state if ".offset_proj." in k]
    assert added and all(state[k].abs().max() == 0 for k in added)


def test_init_with_offsets_is_refused_by_a_run_without_them(tmp_path):
    path, _ = _saved(tmp_path, rar_offsets=True)
    with pytest.raises(TrainError, match="differs in \\['rar_offsets'\\]"):
        read_init(str(path), reduced_config("tiny"))


def test_init_missing_a_weight_outside_the_added_switch_is_refused(tmp_path):
    cfg = reduced_config("tiny")
    state = {k: v for k, v in SpaRC(cfg).state_dict().items() if "out_proj" not in k}
    path = save_checkpoint(tmp_path / "ck.pt", cfg, state)
    model = SpaRC(reduced_config("tiny", rar_offsets=True))
    with pytest.raises(TrainError, match="does not fit the model"):
        load_init(model, read_init(str(path), model.cfg))
