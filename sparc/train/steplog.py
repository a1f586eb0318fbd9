"""A training run's step log (one JSON line per step, rewritten atomically) and its loss plot."""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

from sparc.atomic import atomic_path, atomic_write

log = logging.getLogger(__name__)


@dataclass
class StepRecord:
    step: int  # 1-based: the number of optimizer steps taken after this one
    loss: float
    terms: dict[str, float]
    lr: float
    grad_norm: float
    step_s: float
    frame: str
    num_gt: int
    memory: str
    recording: str = ""  # the frame's DATAROOT ("" in logs written before pooled recordings)

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def read_log(path: str) -> list[StepRecord]:
    if not os.path.exists(path):
        return []
    with open(path, encoding="utf-8") as f:
        return [StepRecord(**json.loads(line)) for line in f if line.strip()]


def write_log(path: str, records: list[StepRecord]) -> None:
    atomic_write(path, "".join(json.dumps(r.to_dict()) + "\n" for r in records))


def plot_losses(records: list[StepRecord], path: str) -> str | None:
    """Loss curve (total and per term of the last layer) as a PNG; None when matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.info("matplotlib not installed: no loss plot")
        return None
    steps = [r.step for r in records]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, [r.loss for r in records], label="total", lw=1)
    if records:
        last = max(int(k[1:].split(".")[0]) for k in records[0].terms)
        for term in (f"l{last}.cls", f"l{last}.box"):
            ax.plot(steps, [r.terms[term] for r in records], label=term, lw=0.8)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return path
