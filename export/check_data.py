"""The check frames stored in the export: per FP32 graph one validation frame's inputs and the torch FP32
outputs, which the OpenVINO backend runs at load to check each compiled graph on the CPU it runs on
(`sparc.runtime.engine.backends.openvino_check`).

One frame per graph, the last validation frame (the decoder's memory carried from the frames before
it), each graph on the torch model's inputs of that graph: check/<graph>.npz with "in.<name>" and
"out.<name>" arrays, compressed. Listed in the manifest's `check_data` with its SHA-256.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sparc.export.cases import cases_from_chain
from sparc.runtime.engine.backends.openvino_check import INPUT_PREFIX, OUTPUT_PREFIX
from sparc.runtime.engine.manifest import file_sha256
from sparc.spec import GRAPH_NAMES

CHECK_DIR = "check"  # the folder of the check frames in the export


def write_check_data(cfg, chain32: list[dict], frames: list[dict], out: Path) -> dict[str, dict]:
    """Writes OUT/check/<graph>.npz for every graph; returns the manifest's `check_data`
    ({graph: {"file", "sha256", "frame"}})."""
    cases = cases_from_chain(cfg, chain32, frames)
    frame = len(frames) - 1
    (out / CHECK_DIR).mkdir(parents=True, exist_ok=True)
    record = {}
    for graph in GRAPH_NAMES:
        case = cases[graph][frame]
        arrays = {f"{INPUT_PREFIX}{k}": np.asarray(v) for k, v in case.inputs.items()}
        arrays.update({f"{OUTPUT_PREFIX}{k}": np.asarray(v) for k, v in case.outputs.items()})
        file = f"{CHECK_DIR}/{graph}.npz"
        np.savez_compressed(out / file, **arrays)
        record[graph] = {"file": file, "sha256": file_sha256(out / file), "frame": frame}
    return record
