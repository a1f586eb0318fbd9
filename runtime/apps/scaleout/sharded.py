"""The parent of a sharded run: starts the workers, hands out scenes longest first, retries a scene whose
worker died, commits scenes in selection order (so the files equal a single run's) and merges the reports."""

from __future__ import annotations

import contextlib
import sys
import time
from collections import deque
from dataclasses import asdict

from sparc.runtime.apps.report import RunSummary, finish
from sparc.runtime.apps.scaleout.plan import (
    ATTEMPTS,
    ScaleoutError,
    SceneResult,
    SceneTask,
    WorkerSpec,
    plan,
    threads_per_worker,
)
from sparc.runtime.apps.scaleout.pools import LocalPool, RayPool
from sparc.runtime.apps.signals import stop_on_signals
from sparc.runtime.engine.timing import DERIVED, STAGES, stats_ms
from sparc.runtime.engine.tracker import TrackIds, TrackStats


def summarize_rows(rows: list[dict], measured: list[bool], warmup: int) -> dict:
    """`Timings.summary()`'s schema from raw per-frame rows (the rows of several workers merge here)."""
    measured_rows = [r for r, m in zip(rows, measured) if m and r] or [r for r in rows if r]
    seen = {k for r in rows for k in r} - set(DERIVED)
    names = [s for s in STAGES if s in seen] + sorted(seen - set(STAGES))
    return {
        "warmup": warmup,
        "warmup_applied": any(measured) and len(measured_rows) < len([r for r in rows if r]),
        "frames": len([r for r in rows if r]),
        "frames_measured": len(measured_rows),
        "percentile_frames": len(measured_rows),
        "stages": {n: stats_ms([r[n] for r in measured_rows if n in r]) for n in names},
        **{d: stats_ms([r[d] for r in measured_rows if d in r]) for d in DERIVED},
    }


class Sharded:
    """Runs `tasks` on a pool; commits scenes in selection order to `writer` (and their tracks, with
    run-wide ids, to `tracks` when given); merges the reports."""

    def __init__(
        self,
        pool,
        tasks: list[SceneTask],
        workers: int,
        writer,
        bar=None,
        warmup: int = 1,
        log=None,
        tracks=None,
    ):
        self.pool, self.tasks, self.n, self.writer, self.bar = pool, tasks, workers, writer, bar
        self.tracks, self.track_ids = tracks, TrackIds()
        self.warmup, self.log = warmup, log or (lambda msg: print(msg, file=sys.stderr))
        self.results: dict[str, SceneResult] = {}
        self.attempts = {t.name: 0 for t in tasks}
        self.reported = {t.name: 0 for t in tasks}  # frames shown on the bar for the current attempt
        self.workers: dict[int, dict] = {}  # wid -> ready info
        self.assigned: dict[int, SceneTask] = {}
        self.retries: list[dict] = []
        self.stopped: str | None = None
        self._next_commit = 0
        self._stop = False

    def stop(self) -> None:
        self._stop = True

    def run(self) -> str:
        """Runs every scene; returns how the run ended ("complete", "interrupted", "stopped (...)")."""
        by_name = {t.name: t for t in self.tasks}
        pending = deque(sorted(self.tasks, key=lambda t: (-t.frames, t.position)))  # longest first
        for _ in range(min(self.n, len(self.tasks)) or 1):
            self.pool.spawn()
        idle: list[int] = []
        try:
            while len(self.results) < len(self.tasks) and not self._stop:
                for ev in self.pool.poll(0.2):
                    self._event(ev, by_name, pending, idle)
                while pending and idle and not self._stop:
                    wid, task = idle.pop(0), pending.popleft()
                    self.attempts[task.name] += 1
                    self.assigned[wid] = task
                    self.pool.assign(wid, task)
                self._commit()
        except KeyboardInterrupt:
            self._stop = True
        except BaseException:
            self.pool.close(kill=True)
            raise
        ended = "complete" if len(self.results) == len(self.tasks) else "interrupted"
        if self.stopped:
            ended = f"stopped ({self.stopped})"
        self.pool.close(kill=ended != "complete")
        self._commit(final=True)
        return ended

    def _event(self, ev, by_name, pending, idle) -> None:
        kind, wid = ev[0], ev[1]
        if kind == "ready":
            self.workers[wid] = {"worker": wid, **ev[2]}
            idle.append(wid)
        elif kind == "setup_error":
            raise ScaleoutError(f"worker {wid} could not start: {ev[2]}")
        elif kind == "frame":
            self.reported[ev[2]] += 1
            if self.bar is not None:
                self.bar.update(1)
        elif kind == "done":
            result = ev[3]
            self.assigned.pop(wid, None)
            idle.append(wid)
            if ev[2] not in self.results:
                self.results[ev[2]] = result
                if result.stopped:
                    self.stopped, self._stop = result.stopped, True
        elif kind in ("died", "error"):
            task = self.assigned.pop(wid, None) if kind == "died" else by_name[ev[2]]
            reason = ev[2] if kind == "died" else ev[3]
            if kind == "error":
                self.assigned.pop(wid, None)
                idle.append(wid)
            else:
                self.workers.pop(wid, None)
                if wid in idle:
                    idle.remove(wid)
                if not self._stop:
                    self.pool.spawn()  # a replacement, so the retry runs on another worker
            if task is None or task.name in self.results:
                return
            self.log(f"sparc-run: scene {task.name} on worker {wid}: {reason}")
            if self.bar is not None and self.reported[task.name]:
                self.bar.total += self.reported[task.name]  # its frames run again
                self.bar.refresh()
            self.reported[task.name] = 0
            if self.attempts[task.name] < ATTEMPTS:
                self.retries.append({"scene": task.name, "worker": wid, "reason": reason})
                pending.appendleft(task)
            else:
                self.results[task.name] = SceneResult(
                    task.name, failed=f"scene failed on {self.attempts[task.name]} workers: {reason}"
                )

    def _commit(self, final: bool = False) -> None:
        """Writes finished scenes in selection order (at the end: every finished one, gaps skipped)."""
        while self._next_commit < len(self.tasks):
            task = self.tasks[self._next_commit]
            result = self.results.get(task.name)
            if result is None:
                if not final:
                    return
                self._next_commit += 1
                continue
            if result.failed:
                for token in task.tokens:
                    self.writer.write(token, [])
                    if self.tracks is not None:
                        self.tracks.write(token, [])
            else:
                for token, boxes in result.boxes:
                    self.writer.write(token, boxes)
                if self.tracks is not None:
                    for token, tracks in self.track_ids.rename(result.tracks):
                        self.tracks.write(token, tracks)
            self._next_commit += 1

    # --- merged outputs ---------------------------------------------------------------------------
    def statuses(self) -> list[dict]:
        out = []
        for task in self.tasks:
            result = self.results.get(task.name)
            if result is None:
                continue
            if result.failed:
                out += [
                    {
                        "index": task.offset + i,
                        "scene": task.name,
                        "sample_token": token,
                        "status": "failed",
                        "reasons": [result.failed],
                        "memory": "",
                        "boxes": 0,
                        "dropped": {},
                        "inputs": {},
                    }
                    for i, token in enumerate(task.tokens)
                ]
                continue
            for i, st in enumerate(result.statuses):
                out.append({**st, "index": task.offset + i})
        return out

    def tracking(self) -> TrackStats:
        """--track: the trackers' stats over every finished scene, as one tracker's over the run."""
        parts = [self.results[t.name].tracking for t in self.tasks if t.name in self.results]
        return TrackStats.merged([p for p in parts if p])

    def latency(self) -> tuple[dict, list[dict]]:
        """(merged summary, per-worker rows with their scenes and summaries)."""
        per: dict[int, tuple[list, list, list]] = {}
        for task in self.tasks:
            result = self.results.get(task.name)
            if result is None or result.failed:
                continue
            rows, measured, scenes = per.setdefault(result.worker, ([], [], []))
            rows += result.rows
            measured += result.measured
            scenes.append(task.name)
        all_rows = [r for w in per.values() for r in w[0]]
        all_measured = [m for w in per.values() for m in w[1]]
        workers = [
            {
                **self.workers.get(wid, {"worker": wid}),
                "scenes": scenes,
                "latency": summarize_rows(rows, measured, self.warmup),
            }
            for wid, (rows, measured, scenes) in sorted(per.items())
        ]
        return summarize_rows(all_rows, all_measured, self.warmup), workers


# sparc-run options a sharded run cannot honour yet; refused rather than silently ignored.
SINGLE_PROCESS_OPTIONS = ("trace", "bag_out", "render")


def _refuse_single_process_options(args) -> None:
    if args.workers < 1:
        raise ScaleoutError(f"--workers {args.workers}: use 1 or more")
    unsupported = [
        f"--{name.replace('_', '-')}" for name in SINGLE_PROCESS_OPTIONS if getattr(args, name, None)
    ]
    if unsupported:
        raise ScaleoutError(
            f"{' '.join(unsupported)} not supported with --workers/--ray yet (per-process outputs and "
            f"state): run without --workers/--ray for them"
        )
    if getattr(args, "repeat", 1) != 1:
        raise ScaleoutError(
            f"--repeat {args.repeat} not supported with --workers/--ray (workers run each scene once): "
            f"run a soak in one process (without --workers/--ray)"
        )


def _pool(args, spec: WorkerSpec, threads: str):
    if args.ray:
        return RayPool(spec, args.ray, int(threads) if threads.isdigit() else 1)
    return LocalPool(spec)


def run_sharded(args) -> int:
    """sparc-run --workers N / --ray ADDRESS: the same outputs as a single run (see the package docstring)."""
    from tqdm import tqdm

    from sparc.runtime.apps.cli_options import detector_config
    from sparc.runtime.apps.outputs import check_outputs
    from sparc.runtime.engine.execution import cpu_cores
    from sparc.runtime.engine.manifest import Manifest
    from sparc.runtime.io.recording import open_recording
    from sparc.runtime.postprocess.submission import ResultsWriter, submission_meta

    _refuse_single_process_options(args)
    check_outputs(args.out, args.latency, None, args.tracks)
    manifest = Manifest.load(args.export_dir)
    cores = cpu_cores()
    threads = threads_per_worker(args.workers, args.threads, cores)
    source = open_recording(
        args.data,
        args.version,
        config=manifest.config,
        split=args.split,
        scenes=args.scenes,
        format=args.format,
        on_error=args.on_error,
        topics=args.topics,
    )
    tasks = plan(source, args.max_frames)
    total = sum(t.frames for t in tasks)
    config = detector_config(args).with_overrides(threads=threads)
    spec = WorkerSpec(
        str(args.export_dir), config, str(args.data), args.version, args.format, args.on_error, args.topics
    )
    pool = _pool(args, spec, threads)
    bar = tqdm(total=total, unit="frame", disable=True if args.no_progress else None, file=sys.stderr)
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        stack.callback(bar.close)
        writer = stack.enter_context(ResultsWriter(args.out, submission_meta()))
        tracks = None
        if args.tracks is not None:
            tracks = stack.enter_context(ResultsWriter(args.tracks, submission_meta(), content="tracks"))
        sharded = Sharded(
            pool, tasks, args.workers, writer, bar=bar, warmup=args.warmup, log=bar.write, tracks=tracks
        )
        with stop_on_signals(sharded.stop, lambda: sharded._stop, "every worker"):
            ended = sharded.run()
    wall = time.perf_counter() - t0
    return finish(args, _summary(args, sharded, manifest, source, ended, wall, threads, cores))


def _summary(args, sharded: Sharded, manifest, source, ended: str, wall: float, threads: str, cores: int):
    """The merged RunSummary of a sharded run, with its scaleout block and per-worker tables."""
    statuses = sharded.statuses()
    latency, workers = sharded.latency()
    first = next(iter(sorted(sharded.workers.items())), (None, {}))[1]
    total = sum(t.frames for t in sharded.tasks)
    summary = RunSummary(
        ended=ended,
        variant=manifest.variant,
        schedule=first.get("schedule", args.schedule),
        backend=first.get("backend", {}),
        runner=f"workers={args.workers}x{threads} threads ({sharded.pool.kind}) ",
        scenes=source.scene_names,
        total=total,
        frames=statuses,
        latency=latency,
        max_views=manifest.config.max_views_per_point,
        input_notes=list(getattr(source, "notes", None) or []),
        tables=[(w["latency"], f"worker {w['worker']}: {len(w['scenes'])} scenes") for w in workers],
        rate=f" {len(statuses) / wall:.2f} frames/s" if wall > 0 else "",
    )
    if args.tracks is not None:
        stats = sharded.tracking()
        summary.tracking, summary.tracking_line = stats.to_dict(), stats.summary()
    summary.extra["repeat"] = 1  # as a single run's report: workers run each scene once
    summary.extra["scaleout"] = {
        "mode": sharded.pool.kind,
        "ray": args.ray,
        "workers": args.workers,
        "threads_per_worker": threads,
        "threads_rule": "--threads" if args.threads else f"max(1, {cores} cores // {args.workers} workers)",
        "wall_s": wall,
        "frames_per_s": len(statuses) / wall if wall > 0 else float("nan"),
        "retries": sharded.retries,
        "failed_scenes": {n: r.failed for n, r in sharded.results.items() if r.failed},
        "scenes": [asdict(t) | {"tokens": len(t.tokens)} for t in sharded.tasks],
        "per_worker": workers,
    }
    return summary
