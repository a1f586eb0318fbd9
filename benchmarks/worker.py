"""One benchmark configuration in its own process: `python -m sparc.benchmarks.worker`.

A worker holds one backend (ONNX Runtime sessions, or one torch model) for the life of the process, so
torch's and ONNX Runtime's thread pools never share a process, and the coordinator (`sparc-bench`) can
interleave repeats of several configurations that are all loaded at once.

Protocol: one JSON command per line on stdin, one reply per command on stdout as a line
`@@sparc-bench <json>` (other output is ignored by the coordinator; a failed command's reply has "error"
and "error_type", the exception's class name). Commands:

- `{"op": "setup", "config": {...}}`: build a `sparc.runtime.Detector` (ONNX Runtime, OpenVINO, or one
  of the benchmark's torch modes as its backend; `"track": true` adds the tracker) and open the
  recording with `open_recording`; a torch.compile backend then runs the configured frames once,
  untimed, so every stage (and radar bucket) the repeats use is compiled before timing;
- `{"op": "repeat"}`: run the configured frames through `Detector.run` with a fresh memory and
  `Timings`; reply with the per-frame stage times (ms) after the warm-up frames and the peak RSS;
- `{"op": "graph", "graph": NAME, "reps": N, "points": P, "warmup": W}`: time one graph N times after W
  untimed calls on a seeded random frame with P valid radar points (the scaling sweep); reply with
  the durations (ms);
- `{"op": "accuracy", "results": PATH, "tracks": PATH | null}`: every frame of the recording split
  through `Detector.run` (a fresh memory, untimed), the detections written to PATH as a nuScenes
  submission (`ResultsWriter`, as sparc-run writes them) and, with tracking, the tracks to "tracks";
- `{"op": "peak", "have": [[engine, precision, device, op], ...]}`: the MatMul and 3x3 Conv peaks of the
  engines and precisions this configuration's graphs run in (GFLOP/s), as {"peaks": [...]}, less those
  in "have" (measured by an earlier worker of the run);
- `{"op": "quit"}`.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
import traceback

import numpy as np

from sparc.runtime.procstats import peak_rss_mb

PREFIX = "@@sparc-bench "


class NullSink:
    """A run's sink that keeps nothing (the benchmark times the write stage, not a file)."""

    def add(self, frame, detections) -> None:
        self.last = (detections.sample_token, len(detections.to_nuscenes()))


class Worker:
    """The state of one configuration: a Detector and the recording it runs."""

    def __init__(self):
        self.config: dict = {}
        self.detector = None
        self.source = None

    @property
    def backend(self):
        return self.detector.backend

    def setup(self, config: dict) -> dict:
        from sparc.runtime.io.recording import open_recording

        start = time.perf_counter()
        self.config = config
        self.detector = self._detector(config)
        self.cfg = self.detector.config
        if config.get("data"):
            self.source = open_recording(
                config["data"],
                config.get("version", "v1.0-mini"),
                config=self.detector,
                split=config.get("split"),
                format="nuscenes",
                on_error="degrade",
            )
            self._compile_pass()
        return {
            "describe": self.detector.describe(),
            "setup_s": time.perf_counter() - start,
            "rss_mb": peak_rss_mb(),
            "pid": os.getpid(),
        }

    def _compile_pass(self) -> None:
        """A torch.compile backend: the configured frames once, untimed, so that the repeats time compiled
        stages; CompileFailed when a stage did not compile (the scheduler turns a stage's error into a
        failed frame, so the backend's record is read here)."""
        backend = self.backend
        if not hasattr(backend, "compile_report"):
            return
        from sparc.benchmarks.torch_compile import CompileFailed

        frames = (f for _, f in zip(range(int(self.config["frames"])), self.source))
        for _ in self.detector.run(frames, sinks=[NullSink()]):
            pass
        self.detector.reset(timings=True)
        errors = backend.compile_report()["errors"]
        if errors:
            raise CompileFailed("; ".join(f"{g}: {why}" for g, why in errors.items()))

    def _detector(self, config: dict):
        from sparc.runtime.engine.detector import Detector
        from sparc.runtime.engine.options import DetectorConfig
        from sparc.runtime.engine.tracker import TrackerConfig

        warmup, track = int(config.get("warmup", 1)), bool(config.get("track"))
        if config["backend"] in ("ort", "openvino"):
            # cpu: the CPU provider alone; cuda: TensorRT and/or CUDA (whichever this build has), then CPU
            # (OpenVINO's graphs that failed there run in ORT's CPU provider)
            providers = config.get("providers") or (["cpu"] if config["device"] == "cpu" else ["auto"])
            providers = providers.split(",") if isinstance(providers, str) else providers
            return Detector.from_export(
                config["export_dir"],
                backend=config["backend"],
                precision=config["precision"],
                schedule=config["schedule"],
                threads=str(config["threads"]) if config.get("threads") else None,
                providers=tuple(providers),
                warmup=warmup,
                tracker=TrackerConfig() if track else None,
            )
        from sparc.benchmarks.torch_backend import make_torch_backend
        from sparc.runtime.engine.manifest import Manifest

        manifest = Manifest.load(config["export_dir"])
        backend = make_torch_backend(
            manifest,
            config["mode"],
            config.get("torch_threads"),
            config["device"],
            compile_backend=config.get("compile_backend") or "inductor",
        )
        # the backend is built here; DetectorConfig only describes it (precision: the graphs' interface)
        precision = backend.precision if backend.precision in ("fp32", "fp16") else "fp32"
        options = DetectorConfig().with_overrides(
            backend="torch",
            precision=precision,
            schedule=config["schedule"],
            warmup=warmup,
            tracker=TrackerConfig() if track else None,
        )
        return Detector(manifest, backend, options)

    def repeat(self) -> dict:
        from sparc.runtime.engine.status import Status

        n, warmup = int(self.config["frames"]), int(self.config["warmup"])
        started = time.time()
        det = self.detector
        det.reset(timings=True)  # a fresh memory and Timings per repeat
        frames = (f for _, f in zip(range(n), self.source))
        results = list(det.run(frames, sinks=[NullSink()]))
        timings = det.timings
        rows = timings.per_frame()
        order = [f for f in timings.done if f in rows]
        measured = order[warmup:]
        ms = [{k: v * 1e3 for k, v in rows[f].items()} for f in measured]
        slots = {s.index: s.inputs.get("radar", {}).get("radar_bucket") for s in det.statuses}
        return {
            "frames": ms,
            "radar_slots": [slots[f] for f in measured if slots.get(f) is not None],
            "frames_run": len(order),
            "frames_ok": sum(d.status == Status.OK for d in results),
            "reasons": sorted({r for d in results for r in d.reasons})[:5],
            "rss_mb": peak_rss_mb(),
            "started": started,
            "ended": time.time(),
            "torch_loaded": "torch" in sys.modules,
            "load_average": os.getloadavg()[0],
            **self._device_memory(),
        }

    def accuracy(self, results: str, tracks: str | None = None) -> dict:
        """Every frame of the recording through the Detector with a fresh memory, the detections to the
        nuScenes submission `results` (and the tracks to `tracks`); the benchmark scores the files."""
        from sparc.runtime.postprocess.submission import ResultsWriter, submission_meta

        det = self.detector
        det.reset(timings=True)
        start = time.perf_counter()
        tracks = tracks if det.tracker is not None else None
        with contextlib.ExitStack() as stack:
            sinks = [stack.enter_context(ResultsWriter(results, submission_meta()))]
            if tracks:
                sinks.append(stack.enter_context(ResultsWriter(tracks, submission_meta(), content="tracks")))
            frames = sum(1 for _ in det.run(self.source, sinks=sinks))
        det.reset(timings=True)
        return {
            "frames": frames,
            "results": results,
            "tracks": tracks,
            "seconds": time.perf_counter() - start,
        }

    def _device_memory(self) -> dict:
        if getattr(self.backend, "device", "cpu") != "cuda":
            return {}
        import torch

        return {"cuda_peak_mb": torch.cuda.max_memory_allocated() / 2**20}

    def graph(self, graph: str, reps: int, points: int, warmup: int = 1) -> dict:
        """Times `graph` `reps` times after `warmup` untimed calls, on one seeded random frame with
        `points` valid radar points (the decoder's memory is carried from call to call)."""
        from sparc.runtime.engine.timing import Timings

        if getattr(self, "_feeds_points", None) != points:
            self._feeds, self._feeds_points = self._graph_feeds(points), points
            self._feeds.update(self.backend.run("radar_encoder", self._feeds))
        feeds = self._feeds
        timings = Timings(warmup=warmup)
        for i in range(warmup + reps):
            with timings.stage(graph, i):
                out = self.backend.run(graph, feeds)
            timings.frame_done(i)
            if graph == "fusion_decoder":  # carry the memory, as a real run does
                feeds.update({s_in: out[s_out] for s_in, s_out in self.backend.specs[graph].state_pairs()})
                feeds["prev_exists"] = np.ones(1, np.float32)
        rows = timings.per_frame()
        return {"ms": [rows[i][graph] * 1e3 for i in range(warmup, warmup + reps)], "rss_mb": peak_rss_mb()}

    def _graph_feeds(self, points: int) -> dict[str, np.ndarray]:
        """A plausible frame with `points` valid radar points, random image features (the camera graph
        is not part of the sweep) and zeroed memory."""
        from sparc.spec import initial_state
        from sparc.synth.frames import random_frame

        frame = random_frame(self.cfg, points)
        specs = self.backend.specs
        rng = np.random.default_rng(1)
        for t in specs["camera_backbone"].outputs:
            frame[t.name] = rng.standard_normal(t.shape).astype(t.dtype)
        frame.update(initial_state(specs["fusion_decoder"]))
        frame["prev_exists"] = np.zeros(1, np.float32)
        return frame

    def peak(self, have: list[list[str]] = ()) -> dict:
        """{"peaks": [{"engine", "precision", "device", "op", "gflops", "n", "by_size"}]}: one per engine,
        precision and op (MatMul; Conv where an exported Conv runs in that precision) this
        configuration's graphs run in (OpenVINO `best` may mix several), less the (engine, precision,
        device, op) keys in `have` (another worker of the run measured them already)."""
        from sparc.benchmarks import peak as pk
        from sparc.runtime.engine.execution import cpu_cores

        c, threads, known = self.config, cpu_cores(), {tuple(k) for k in have}
        if c["backend"] == "torch":
            dtype = pk.TORCH_DTYPES[c["precision"]]
            if ("torch", dtype, c["device"], "MatMul") in known:
                return {"peaks": []}
            best = pk.best_peak(pk.torch_matmul_peak, dtype=dtype, threads=threads, device=c["device"])
            return {
                "peaks": [
                    {"engine": "torch", "precision": dtype, "device": c["device"], "op": "MatMul", **best}
                ]
            }
        out = []  # the CPU's peaks (in GPU mode the GPU's peak comes from the torch worker)
        for engine, precision in sorted(set(pk.engines_of(self.detector.describe()))):
            out += [p for p in _cpu_peaks(engine, precision, threads, known) if p is not None]
        return {"peaks": out}

    def handle(self, cmd: dict) -> dict:
        op = cmd.get("op")
        if op == "setup":
            return self.setup(cmd["config"])
        if op == "repeat":
            return self.repeat()
        if op == "graph":
            return self.graph(cmd["graph"], int(cmd["reps"]), int(cmd["points"]), int(cmd.get("warmup", 1)))
        if op == "accuracy":
            return self.accuracy(cmd["results"], cmd.get("tracks"))
        if op == "peak":
            return self.peak(cmd.get("have", []))
        raise ValueError(f"unknown op {op!r}")


def _cpu_peaks(engine: str, precision: str, threads: int, known: set[tuple]) -> list[dict | None]:
    """The MatMul and (for the precisions an exported Conv runs in) 3x3 Conv peaks of one CPU engine and
    precision, None for a key in `known` or a Conv peak the precision has none of."""
    from sparc.benchmarks import peak as pk

    ort = engine == "onnxruntime"
    base = {"engine": engine, "precision": precision, "device": "cpu"}
    matmul = conv = None
    if (engine, precision, "cpu", "MatMul") not in known:
        fn = pk.ort_matmul_peak if ort else pk.openvino_matmul_peak
        matmul = {**base, "op": "MatMul", **pk.best_peak(fn, precision=precision, threads=threads)}
    if precision in ("fp32", "int8", "bf16") and (engine, precision, "cpu", "Conv") not in known:
        fn = pk.ort_conv_peak if ort else pk.openvino_conv_peak
        conv = {**base, "op": "Conv", **pk.best_conv_peak(fn, precision=precision, threads=threads)}
    return [matmul, conv]


def reply(doc: dict) -> None:
    sys.stdout.write(PREFIX + json.dumps(doc) + "\n")
    sys.stdout.flush()


def main() -> int:
    worker = Worker()
    for line in sys.stdin:
        if not line.strip():
            continue
        cmd = json.loads(line)
        if cmd.get("op") == "quit":
            reply({"ok": True})
            return 0
        try:
            reply({"ok": True, **worker.handle(cmd)})
        except Exception as e:  # reported to the coordinator, which records the configuration as failed
            reply(
                {
                    "ok": False,
                    "error": f"{type(e).__name__}: {e}",
                    "error_type": type(e).__name__,
                    "traceback": traceback.format_exc()[-4000:],
                }
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
