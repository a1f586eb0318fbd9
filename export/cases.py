"""The per-graph check cases of a torch FP32 chain: each graph's inputs and outputs on each frame."""

from __future__ import annotations

import numpy as np

from sparc.export.fp16 import Case
from sparc.spec import GRAPH_NAMES, graph_specs


def cases_from_chain(cfg, chain: list[dict], frames: list[dict]) -> dict[str, list[Case]]:
    """Per graph, per frame: the torch FP32 inputs and outputs of that graph."""
    specs = graph_specs(cfg, "fp32")
    dec = specs["fusion_decoder"]
    out, state = {g: [] for g in GRAPH_NAMES}, None
    for frame, outs in zip(frames, chain):
        state = state or {t.name: np.zeros(t.shape, t.dtype) for t in dec.state_inputs}
        available = {**frame, **state, **outs}
        for g in GRAPH_NAMES:
            out[g].append(
                Case(
                    {t.name: available[t.name] for t in specs[g].inputs},
                    {t.name: outs[t.name] for t in specs[g].outputs},
                )
            )
        state = {s_in: outs[s_out] for s_in, s_out in dec.state_pairs()}
    return out
