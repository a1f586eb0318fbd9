"""Parameter count and torch eager FP32 forward time of each preset (one frame, after warm-up).

    python -m sparc.benchmarks.model_forward [--variants tiny small base large] [--threads 2] [--repeats 5]
        [--json benchmarks/results/model_forward.json]

Inputs are a seeded random frame at each preset's full size (6 cameras, `max_radar_points` radar slots, of
which `--radar-points` are valid) with zeroed memory, then one more frame with the memory carried over, so the
timed frames exercise the temporal path. Reports the median and the min-max of the timed repeats per stage.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np
import torch

from sparc.config import get_config
from sparc.model import build_model
from sparc.reference import TorchReference
from sparc.synth.frames import random_frame


def time_variant(name: str, repeats: int, radar_points: int) -> dict:
    cfg = get_config(name)
    torch.manual_seed(0)
    ref = TorchReference(build_model(cfg))
    frame = random_frame(cfg, radar_points)
    _, state = ref.run_frame({**frame, "prev_exists": np.zeros(1, np.float32)})
    times = {"camera_backbone": [], "radar_encoder": [], "fusion_decoder": [], "frame": []}
    for i in range(repeats + 1):  # the first pass is warm-up
        t0 = time.perf_counter()
        cam = ref.run_graph("camera_backbone", frame)
        t1 = time.perf_counter()
        rad = ref.run_graph("radar_encoder", frame)
        t2 = time.perf_counter()
        dec = ref.run_graph("fusion_decoder", {**frame, **state, **cam, **rad})
        t3 = time.perf_counter()
        if i:
            for k, v in zip(times, (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
                times[k].append(v * 1e3)
        state = {a: dec[b] for a, b in ref.specs["fusion_decoder"].state_pairs()}
    params = {
        k: sum(p.numel() for p in m.parameters())
        for k, m in (("camera", ref.model.camera), ("radar", ref.model.radar), ("decoder", ref.model.decoder))
    }
    return {
        "variant": name,
        "params": params,
        "params_total": sum(params.values()),
        "ms": {k: {"median": statistics.median(v), "min": min(v), "max": max(v)} for k, v in times.items()},
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", nargs="+", default=["tiny", "small", "base", "large"])
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    ap.add_argument("--repeats", type=int, default=5, help="timed frames after one warm-up frame")
    ap.add_argument("--radar-points", type=int, default=1200, help="valid radar points per frame")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = [time_variant(v, args.repeats, args.radar_points) for v in args.variants]
    print(
        f"{'variant':8} {'params (M)':>10} {'camera':>16} {'radar':>16} {'decoder':>16} {'frame':>16}   (ms, median [min-max])"
    )
    for r in rows:
        cells = [
            f"{r['ms'][k]['median']:6.1f} [{r['ms'][k]['min']:.0f}-{r['ms'][k]['max']:.0f}]"
            for k in ("camera_backbone", "radar_encoder", "fusion_decoder", "frame")
        ]
        print(f"{r['variant']:8} {r['params_total'] / 1e6:10.2f} " + " ".join(f"{c:>16}" for c in cells))
    if args.json:
        meta = {
            "machine": platform.processor() or platform.machine(),
            "torch": torch.__version__,
            "threads": args.threads,
            "command": "python -m sparc.benchmarks.model_forward " + " ".join(argv or []),
        }
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
