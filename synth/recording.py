"""`make_recording`: a whole synthetic nuScenes- or TruckScenes-format recording in one call (tables, files,
splits, faults)."""

from __future__ import annotations

import dataclasses
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from sparc.synth.errors import RecordingArgumentError
from sparc.synth.faults import FAULT_SCENE, apply_faults
from sparc.synth.randomise import Randomisation, for_layout
from sparc.synth.rig import FORMATS, RecordingFormat
from sparc.synth.tables import STYLES, RecordingWriter, write_splits
from sparc.synth.world import LAYOUTS, plan_scene

SPLIT_MAIN, SPLIT_FAULTS, SPLIT_ALL = "synthetic_val", "synthetic_faults", "synthetic_all"
SPLIT_TRAIN = "synthetic_train"  # with val_scenes > 0; SPLIT_MAIN (synthetic_val) is then the held-out part
VAL_SEED_OFFSET = 1_000_003  # default val seed = seed + this (disjoint from any train seed in use)


def make_recording(
    out_dir: str | os.PathLike,
    scenes: int = 2,
    frames: int = 10,
    seed: int = 0,
    faults: bool = False,
    version: str = "v1.0-mini",
    style: str = "flat",
    layout: str = "slots",
    val_scenes: int = 0,
    val_seed: int | None = None,
    format: str = "nuscenes",
    randomisation: Randomisation | None = None,
    camera_sweeps: bool = True,
) -> dict:
    """Writes a synthetic recording to `out_dir` (the DATAROOT); returns a summary.

    format: "nuscenes" (6 cameras, 5 radars, the 13 nuScenes tables) or "truckscenes" (4 cameras, 6 4D
    radars, the 14 TruckScenes tables, objects out to 150 m; flat style, slots layout, no faults scene):
    rig.FORMATS, read back by `sparc-run --format FORMAT`.

    scenes x frames keyframes at 2 Hz (nuScenes: cameras 12 Hz, radars 13 Hz as sweeps); `faults` adds
    FAULT_SCENE with one broken input per FAULT_KINDS entry, listed in DATAROOT/faults.json.
    Splits (DATAROOT/<version>/splits.json): SPLIT_MAIN (the normal scenes), SPLIT_FAULTS, SPLIT_ALL.
    With val_scenes > 0 the `scenes` scenes (seed `seed`, named scene-0001...) form SPLIT_TRAIN and
    val_scenes more scenes drawn from `val_seed` (default seed + VAL_SEED_OFFSET; named scene-v0001...)
    form SPLIT_MAIN: disjoint seeds, so no val scene shares a layout, texture or noise draw with training.
    style: "flat" (render.py, the default the tests pin) or "textured" (texture.py); layout: "slots" (the
    fixed arrangement) or "random" (world.plan_scene: all classes, sizes, speeds, occlusion, scenery).
    randomisation: the domain randomisation knobs (randomise.Randomisation; default: the layout's preset,
    randomise.FULL for "random", randomise.SLOTS for "slots"); one seed gives the same bytes for any.
    camera_sweeps=False writes camera images at the keyframes only (the 12 Hz sweeps between them are
    about 5/6 of a scene's renders and no training or evaluation reads them).
    Raises RecordingArgumentError (a ValueError) for no scenes, fewer than one frame, an unknown format,
    a style, layout or faults scene the format does not have, or a val seed equal to the train seed.
    """
    if scenes < 0 or frames < 1 or val_scenes < 0 or (scenes + val_scenes == 0 and not faults):
        raise RecordingArgumentError(
            f"scenes={scenes}, val_scenes={val_scenes}, frames={frames}: need frames >= 1 and at least one scene"
        )
    fmt = _format(format, style, layout, faults)
    val_seed = seed + VAL_SEED_OFFSET if val_seed is None else val_seed
    if val_scenes and val_seed == seed:
        raise RecordingArgumentError(
            f"val_seed={val_seed} equals seed: the splits must come from disjoint seeds"
        )
    rand = for_layout(layout, randomisation)
    start = time.perf_counter()
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    names = [f"scene-{i + 1:04d}" for i in range(scenes)]
    plans = [plan_scene(seed, i, name, frames, layout, fmt, rand) for i, name in enumerate(names)]
    val_names = [f"scene-v{i + 1:04d}" for i in range(val_scenes)]
    plans += [plan_scene(val_seed, i, name, frames, layout, fmt, rand) for i, name in enumerate(val_names)]
    if faults:
        plans.append(plan_scene(seed, scenes, FAULT_SCENE, frames, layout, fmt, rand))
    with ThreadPoolExecutor(max_workers=2) as pool:
        writer = RecordingWriter(root, seed, pool, style, fmt, camera_sweeps)
        for plan in plans:
            writer.add_scene(plan)
        writer.flush()
    manifest = apply_faults(writer, plans[-1]) if faults else []
    writer.write_tables(version)
    if val_scenes:
        splits = {SPLIT_TRAIN: names, SPLIT_MAIN: val_names, SPLIT_ALL: [p.name for p in plans]}
    else:
        splits = {SPLIT_MAIN: names, SPLIT_ALL: [p.name for p in plans]}
    if faults:
        splits[SPLIT_FAULTS] = [FAULT_SCENE]
    write_splits(root, version, splits)
    (root / "faults.json").write_text(json.dumps(manifest, indent=1))
    size = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
    return {
        "dataroot": str(root),
        "format": fmt.name,
        "style": style,
        "layout": layout,
        "camera_sweeps": camera_sweeps,
        "randomisation": dataclasses.asdict(rand),
        "seeds": {"train" if val_scenes else "main": seed, **({"val": val_seed} if val_scenes else {})},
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


def _format(name: str, style: str, layout: str, faults: bool) -> RecordingFormat:
    """The recording format `name`; RecordingArgumentError for a style, layout or faults scene it lacks."""
    if name not in FORMATS:
        raise RecordingArgumentError(f"format={name!r}: use one of {list(FORMATS)}")
    fmt = FORMATS[name]
    if style not in STYLES or layout not in LAYOUTS:
        raise RecordingArgumentError(
            f"style={style!r}, layout={layout!r}: expected one of {STYLES}, {LAYOUTS}"
        )
    if style not in fmt.styles or layout not in fmt.layouts:
        raise RecordingArgumentError(
            f"style={style!r}, layout={layout!r}: the {name} format has styles {fmt.styles} and layouts "
            f"{fmt.layouts}; use those (or format='nuscenes' for the others)"
        )
    if faults and not fmt.faults:
        raise RecordingArgumentError(
            f"faults=True: the faults scene breaks nuScenes channels; drop --faults for format={name!r}"
        )
    return fmt
