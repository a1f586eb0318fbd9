"""Overfit: a reduced tiny trained on the 2 keyframes of a generated scene detects its objects.

The overfit run keeps the camera backbone at its initial weights: at the test's 64x160 images the
ResNet-18's backward and its AdamW update are most of a step (its 11M weights, not the pixels), and
what the run pins is the rest of the loop (targets, matching, losses, memory, optimizer, schedule). That
the backbone trains is the cheap test beside it. Marked `slow` (deselect with `-m "not slow"`)."""

import numpy as np
import pytest
import torch

from sparc.runtime.preprocess.memory import MemoryState
from sparc.synth import make_recording
from sparc.train.trainer import Trainer

from .conftest import fast_config


def _backbone(trainer) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in trainer.model.camera.backbone.named_parameters()}


# With the backbone fixed (seed 1, an AVX2-only CPU, 1 thread): at step 400 of 600 one object was still
# 0.65 m off; at step 600 every object was within 0.17 m with scores >= 0.82. A step costs about 0.16 CPU
# s there, against 0.44 with the backbone trained, which needed 1000 steps (500 left one traffic cone
# 1.06 m off; 700 left one at 0.29 m with score 0.16 on this CPU). Without query denoising: with the
# default 5 groups the 64-wide test model left one box 0.73 m off after 700 steps (denoising is for
# convergence at full size; this test pins the matching path). With the sine embeddings' cosines as
# sin(t + pi/2) (outputs within 5e-6) the trajectory moved: at step 600 one object scored 0.50 (the bar),
# at step 700 every object scored >= 0.82 within 0.06 m (AVX-512 EPYC, 1 thread).
STEPS, LR = 700, 2e-3
# The recipe these numbers were measured with: no augmentation or sensor dropout (an overfit test of the
# matching path, not of generalisation) and alpha in the main group.
PINNED_RECIPE = dict(
    augment=False,
    drop_radar_prob=0.0,
    drop_radar_sensor_prob=0.0,
    drop_camera_prob=0.0,
    rar_alpha_lr_mult=None,
)


def _detections(trainer):
    """Per frame (in time order, memory carried as at inference): (targets, scores, labels, boxes)."""
    model, data = trainer.model.eval(), trainer.data
    memory, out = MemoryState(model.specs["fusion_decoder"]), []
    with torch.no_grad():
        for i, frame in enumerate(data.frames):
            prepared = data.prepared(i)
            feeds, _ = memory.feeds(frame)
            named = {k: torch.from_numpy(v) for k, v in {**prepared.arrays, **feeds}.items()}
            state = {s: named.pop(s) for s, _ in memory.pairs}
            dets, new_state = model(named, state)
            memory.commit(frame, {o: new_state[s].numpy() for s, o in memory.pairs})
            out.append(
                (prepared.targets, dets["scores"].numpy(), dets["labels"].numpy(), dets["boxes"].numpy())
            )
    return out


@pytest.mark.slow
def test_overfit_two_frames_detects_every_object(tmp_path):
    rec = tmp_path / "rec"
    make_recording(rec, scenes=1, frames=2, seed=1)
    tc = fast_config(
        rec,
        tmp_path / "o.pt",
        steps=STEPS,
        lr=LR,
        weight_decay=0.0,
        warmup_steps=20,
        backbone_lr_mult=1.0,
        dn_groups=0,
        threads=1,  # the thread count STEPS was measured with (another one takes another trajectory)
        **PINNED_RECIPE,
    )
    trainer = Trainer(tc)
    frozen = _backbone(trainer)
    for p in trainer.model.camera.backbone.parameters():
        p.requires_grad_(False)  # no gradient: backward stops at the backbone, AdamW skips its weights
    result = trainer.run()
    losses = [r.loss for r in result.records]
    assert np.mean(losses[-20:]) < 0.2 * np.mean(losses[:20])
    for targets, scores, labels, boxes in _detections(trainer):
        for label, code in zip(targets.labels, targets.codes):
            dist = np.linalg.norm(boxes[:, :3] - code[:3], axis=1)
            hit = (labels == label) & (dist < 0.5) & (scores > 0.5)
            assert hit.any(), f"class {label} at {code[:3]}: nearest {dist[labels == label].min():.2f} m"
    assert all(torch.equal(v, frozen[k]) for k, v in _backbone(trainer).items())


def test_a_training_step_moves_every_camera_backbone_weight(recording, tmp_path):
    """The backbone the overfit run keeps fixed does train: one step changes each of its tensors."""
    trainer = Trainer(fast_config(recording, tmp_path / "b.pt", steps=1))
    before = _backbone(trainer)
    trainer.run()
    unchanged = [k for k, v in _backbone(trainer).items() if torch.equal(v, before[k])]
    assert not unchanged, f"backbone weights a step left unchanged: {unchanged}"
