"""`make_recording`: a whole synthetic nuScenes-format recording in one call (tables, files, splits, faults)."""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from sparc.synth.errors import RecordingArgumentError
from sparc.synth.faults import FAULT_SCENE, apply_faults
from sparc.synth.tables import RecordingWriter, write_splits
from sparc.synth.world import plan_scene

SPLIT_MAIN, SPLIT_FAULTS, SPLIT_ALL = "synthetic_val", "synthetic_faults", "synthetic_all"


def make_recording(
    out_dir: str | os.PathLike,
    scenes: int = 2,
    frames: int = 10,
    seed: int = 0,
    faults: bool = False,
    version: str = "v1.0-mini",
) -> dict:
    """Writes a synthetic nuScenes-format recording to `out_dir` (the DATAROOT); returns a summary.

    scenes x frames keyframes at 2 Hz (cameras 12 Hz, radars 13 Hz as sweeps); `faults` adds
    FAULT_SCENE with one broken input per FAULT_KINDS entry, listed in DATAROOT/faults.json.
    Splits (DATAROOT/<version>/splits.json): SPLIT_MAIN (the normal scenes), SPLIT_FAULTS, SPLIT_ALL.
    Raises RecordingArgumentError (a ValueError) for no scenes or fewer than one frame.
    """
    if scenes < 0 or frames < 1 or (scenes == 0 and not faults):
        raise RecordingArgumentError(
            f"scenes={scenes}, frames={frames}: need frames >= 1 and at least one scene"
        )
    start = time.perf_counter()
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    names = [f"scene-{i + 1:04d}" for i in range(scenes)]
    plans = [plan_scene(seed, i, name, frames) for i, name in enumerate(names)]
    if faults:
        plans.append(plan_scene(seed, scenes, FAULT_SCENE, frames))
    with ThreadPoolExecutor(max_workers=2) as pool:
        writer = RecordingWriter(root, seed, pool)
        for plan in plans:
            writer.add_scene(plan)
        writer.flush()
    manifest = apply_faults(writer, plans[-1]) if faults else []
    writer.write_tables(version)
    splits = {SPLIT_MAIN: names, SPLIT_ALL: [p.name for p in plans]}
    if faults:
        splits[SPLIT_FAULTS] = [FAULT_SCENE]
    write_splits(root, version, splits)
    (root / "faults.json").write_text(json.dumps(manifest, indent=1))
    size = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
    return {
        "dataroot": str(root),
        "version": version,
        "scenes": [p.name for p in plans],
        "splits": splits,
        "faults": manifest,
        "num_samples": len(writer.tables["sample"]),
        "num_sample_data": len(writer.tables["sample_data"]),
        "num_annotations": len(writer.tables["sample_annotation"]),
        "bytes": size,
        "seconds": time.perf_counter() - start,
    }
