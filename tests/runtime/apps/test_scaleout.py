"""Scene-sharded runs (runtime/apps/scaleout.py): identical merged results, retries, the report's schema, Ray.

One real tiny export (conftest.tiny_export) on the generated recording with 2 scenes x 3 frames plus the
faults scene; every sharded run is compared byte for byte with one single-process run."""

from __future__ import annotations

import importlib.util
import itertools
import json

import pytest

from sparc.runtime.apps.report import EXIT_OK
from sparc.runtime.apps.run import main
from sparc.runtime.apps.scaleout.plan import SceneResult, SceneTask, threads_per_worker
from sparc.runtime.apps.scaleout.sharded import Sharded, summarize_rows

REPORT_KEYS = {
    "command",
    "ended",
    "export_dir",
    "variant",
    "precision",
    "schedule",
    "backend",
    "machine",
    "data",
    "frames_total",
    "counts",
    "results",
    "latency",
    "frames",
}


def _args(export, rec, out, *extra):
    return [str(export), "--data", str(rec), "--version", "v1.0-mini", "--out", str(out / "results.json")]


def _run(export, rec, out, *extra):
    out.mkdir(parents=True, exist_ok=True)
    argv = [*_args(export, rec, out), "--no-progress", "--schedule", "sequential", *extra]
    assert main(argv) == EXIT_OK
    return (out / "results.json").read_bytes(), json.loads((out / "results.latency.json").read_text())


@pytest.fixture(scope="module")
def single(tiny_export, small_recording, tmp_path_factory):
    return _run(tiny_export, small_recording, tmp_path_factory.mktemp("single"))


def _frames(report: dict) -> list[dict]:
    """The report's frame records less rss_mb (each process has its own)."""
    return [{k: v for k, v in f.items() if k != "rss_mb"} for f in report["frames"]]


def _same(single, sharded):
    (res1, rep1), (res2, rep2) = single, sharded
    assert res2 == res1  # byte-identical submission, same sample order
    assert _frames(rep2) == _frames(rep1)  # same per-frame statuses (degraded frames included)
    assert REPORT_KEYS <= set(rep1) and REPORT_KEYS <= set(rep2)
    assert set(rep2["latency"]) == set(rep1["latency"])
    assert set(rep2["latency"]["stages"]) == set(rep1["latency"]["stages"])
    for w in rep2["scaleout"]["per_worker"]:
        assert set(w["latency"]) == set(rep1["latency"])


def test_two_workers_equal_one_process_even_when_a_worker_is_killed(
    single, tiny_export, small_recording, tmp_path, monkeypatch
):
    """--workers 2 with a worker that dies after frame 1 of the first scene (once): the scene runs again
    on another worker, and the merged files equal the single run's (the faults scene included)."""
    assert any(f["status"] == "degraded" for f in single[1]["frames"])  # the faults scene is in
    scene = single[1]["data"]["scenes"][0]
    marker = tmp_path / "crashed"
    monkeypatch.setenv("SPARC_SCALEOUT_CRASH", f"{scene}:1:{marker}")
    crashed = _run(tiny_export, small_recording, tmp_path / "crash", "--workers", "2")
    assert marker.exists()
    _same(single, crashed)
    scaleout = crashed[1]["scaleout"]
    assert [r["scene"] for r in scaleout["retries"]] == [scene] and not scaleout["failed_scenes"]
    assert scaleout["threads_per_worker"] == threads_per_worker(2, None, crashed[1]["machine"]["cores"])
    assert crashed[1]["counts"] == single[1]["counts"]


class _FakePool:
    """Workers that finish scenes in reverse order, and one scene that always kills its worker."""

    kind = "fake"

    def __init__(self, bad: str):
        self.bad, self.next, self.queue, self.out = bad, 0, [], []

    def spawn(self):
        self.out.append(("ready", self.next, {}))
        self.next += 1
        return self.next - 1

    def assign(self, wid, task):
        if task.name == self.bad:
            self.out.append(("died", wid, "killed"))
        else:
            boxes = [(t, [{"t": t}]) for t in task.tokens]
            tracks = [
                (t, [{"tracking_id": "1"}, {"tracking_id": str(2 + k)}]) for k, t in enumerate(task.tokens)
            ]
            result = SceneResult(task.name, wid, boxes, tracks=tracks)
            self.queue.insert(0, ("done", wid, task.name, result))

    def poll(self, timeout):
        out, self.out = self.out, []
        if not out and self.queue:
            out.append(self.queue.pop(0))
        return out

    def close(self, kill=False):
        pass


class _Writer:
    def __init__(self):
        self.items = []

    def write(self, token, boxes):
        self.items.append((token, boxes))


def test_commit_order_is_the_selection_order_and_a_twice_failed_scene_is_reported():
    tasks = [
        SceneTask(f"s{i}", i, 3 * i, 3 - (i == 1), tuple(f"t{i}{j}" for j in range(3))) for i in range(4)
    ]
    writer = _Writer()
    sharded = Sharded(_FakePool(bad="s2"), tasks, 2, writer, log=lambda msg: None)
    assert sharded.run() == "complete"
    assert [t for t, _ in writer.items] == [t for task in tasks for t in task.tokens]
    assert writer.items[6][1] == []  # the failed scene: empty box lists keep the submission evaluable
    assert "killed" in sharded.results["s2"].failed and len(sharded.retries) == 1
    statuses = sharded.statuses()
    assert [s["index"] for s in statuses if s["status"] == "failed"] == [6, 7, 8]


def test_merged_statistics_come_from_raw_rows():
    rows = [{"read": 0.001 * i, "frame_wall": 0.01} for i in range(1, 5)]
    s = summarize_rows(rows, [False, True, True, True], warmup=1)
    assert s["frames"] == 4 and s["frames_measured"] == 3 and s["warmup_applied"]
    assert s["stages"]["read"]["p50"] == pytest.approx(3.0)


@pytest.mark.skipif(
    importlib.util.find_spec("ray") is None, reason="Ray is not installed (sparc-deploy[ray])"
)
def test_ray_local_cluster_equals_one_process(single, tiny_export, small_recording, tmp_path):
    _same(single, _run(tiny_export, small_recording, tmp_path / "ray", "--ray", "local", "--workers", "2"))


@pytest.mark.parametrize(
    "option", [["--render", "pictures"], ["--trace", "trace.json"], ["--bag-out", "detections.mcap"]]
)
def test_options_a_sharded_run_cannot_honour_are_refused_not_ignored(
    dummy_export, small_recording, tmp_path, capsys, option
):
    from sparc.runtime.apps.report import EXIT_SETUP

    argv = [*_args(dummy_export, small_recording, tmp_path), "--workers", "2", "--no-progress", *option]
    assert main(argv) == EXIT_SETUP
    assert f"{option[0]} not supported with --workers/--ray" in capsys.readouterr().err
    assert not (tmp_path / "results.json").exists()


def test_track_is_not_among_the_refused_options(dummy_export, small_recording, tmp_path, capsys):
    from sparc.runtime.apps.report import EXIT_SETUP

    argv = [*_args(dummy_export, small_recording, tmp_path), "--workers", "2", "--no-progress"]
    assert main([*argv, "--track", "--trace", "trace.json"]) == EXIT_SETUP
    err = capsys.readouterr().err
    assert "--trace not supported with --workers/--ray" in err and "--track" not in err


class _InProcessPool:
    """LocalPool's events from Detectors in this process (so a test's monkeypatch reaches the graphs)."""

    kind = "in-process"

    def __init__(self, spec):
        self.spec, self.events, self.dets, self._next = spec, [], {}, 0

    def spawn(self):
        from sparc.runtime.apps.scaleout.worker import _detector

        wid, self._next = self._next, self._next + 1
        self.dets[wid] = det = _detector(self.spec)
        self.events.append(("ready", wid, {"pid": 0, "backend": {}, "schedule": det.schedule.value}))
        return wid

    def assign(self, wid, task):
        from sparc.runtime.apps.scaleout.worker import run_scene

        result = run_scene(self.dets[wid], self.spec, task)
        result.worker = wid
        self.events.append(("done", wid, task.name, result))

    def poll(self, timeout):
        out, self.events = self.events, []
        return out

    def close(self, kill=False):
        for det in self.dets.values():
            det.close()


# --- --track on workers: each worker tracks its scenes, the parent renames the ids ---------------


def _tracked_run(export, rec, out, *extra) -> dict:
    _run(export, rec, out, "--track", *extra)
    return {
        "tracks": (out / "results.tracks.json").read_bytes(),
        "report": json.loads((out / "results.latency.json").read_text()),
    }


@pytest.fixture(scope="module")
def tracked(dummy_export, small_recording, tmp_path_factory):
    """One process --track, and --workers 2 --track with a worker killed after frame 1 of the first scene
    (once: the scene is retried from its start on a worker that may have tracked another scene)."""
    root = tmp_path_factory.mktemp("tracked")
    single = _tracked_run(dummy_export, small_recording, root / "single")
    scene = single["report"]["data"]["scenes"][0]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SPARC_SCALEOUT_CRASH", f"{scene}:1:{root / 'crashed'}")
        sharded = _tracked_run(dummy_export, small_recording, root / "sharded", "--workers", "2")
    assert (root / "crashed").exists()
    return single, sharded


@pytest.fixture(scope="module")
def tracked_in_process(dummy_export, small_recording, tmp_path_factory):
    """--workers 2 --track on in-process workers: both are ready before the first scene is assigned, so
    both run scenes (real worker processes may not, when one starts slowly)."""
    from sparc.runtime.apps.scaleout import sharded as scaleout

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(scaleout, "LocalPool", _InProcessPool)
        out = tmp_path_factory.mktemp("tracked_in_process")
        return _tracked_run(dummy_export, small_recording, out, "--workers", "2")


def _ids_by_scene(tracks: bytes, report: dict) -> dict[str, set[str]]:
    scene_of = {f["sample_token"]: f["scene"] for f in report["frames"]}
    out: dict[str, set[str]] = {}
    for token, rows in json.loads(tracks)["results"].items():
        out.setdefault(scene_of[token], set()).update(r["tracking_id"] for r in rows)
    return out


def test_sharded_track_writes_the_single_process_tracking_submission(tracked):
    """Same file, byte for byte: the same boxes, meta and ids (so the same id partition)."""
    single, sharded = tracked
    rows = [r["tracking_id"] for rs in json.loads(single["tracks"])["results"].values() for r in rs]
    assert len(set(rows)) < len(rows)  # tracks that span frames: the partition is not trivial
    assert sharded["tracks"] == single["tracks"]


def test_sharded_tracking_ids_are_unique_across_workers(tracked_in_process):
    sharded = tracked_in_process
    workers = [w for w in sharded["report"]["scaleout"]["per_worker"] if w["scenes"]]
    assert len(workers) >= 2
    by_scene = _ids_by_scene(sharded["tracks"], sharded["report"])
    for w, other in itertools.combinations(workers, 2):
        mine = set().union(*(by_scene[s] for s in w["scenes"]))
        theirs = set().union(*(by_scene[s] for s in other["scenes"]))
        assert mine and theirs and not mine & theirs


def test_sharded_track_stage_and_tracker_stats_are_in_the_merged_report(tracked):
    single, sharded = tracked
    assert "track" in sharded["report"]["latency"]["stages"]
    assert all("track" in w["latency"]["stages"] for w in sharded["report"]["scaleout"]["per_worker"])
    assert sharded["report"]["tracking"] == single["report"]["tracking"]


def test_a_scenes_tracks_are_renamed_at_the_commit_so_two_workers_never_share_an_id(tmp_path):
    """Every worker numbers its scenes' tracks from 1; the committed tracking file has each scene's ids
    apart, and is a loadable submission."""
    from sparc.runtime.postprocess.submission import ResultsWriter

    tasks = [SceneTask(f"s{i}", i, 2 * i, 2, (f"t{i}0", f"t{i}1")) for i in range(3)]
    pool = _FakePool(bad="")
    with ResultsWriter(tmp_path / "tracks.json", {}) as tracks:
        assert Sharded(pool, tasks, 2, _Writer(), log=lambda msg: None, tracks=tracks).run() == "complete"
    results = json.loads((tmp_path / "tracks.json").read_text())["results"]
    ids = [{r["tracking_id"] for t in task.tokens for r in results[t]} for task in tasks]
    assert all(ids) and not any(a & b for a, b in itertools.combinations(ids, 2))


def _warning(err: str) -> list[str]:
    return [line for line in err.splitlines() if "perspective-aggregation sampling points" in line]


def test_sharded_run_warns_of_dropped_views_as_one_process_does(
    dummy_export, small_recording, tmp_path, monkeypatch, dummy, capsys
):
    from sparc.runtime.apps.scaleout import sharded as scaleout

    dummy.report_views_dropped(monkeypatch, itertools.cycle([2]))
    monkeypatch.setattr(scaleout, "LocalPool", _InProcessPool)
    one, sharded = tmp_path / "one", tmp_path / "sharded"
    _run(dummy_export, small_recording, one, "--split", "synthetic_val")
    single_err = capsys.readouterr().err
    _run(dummy_export, small_recording, sharded, "--split", "synthetic_val", "--workers", "2")
    sharded_err = capsys.readouterr().err
    report = json.loads((sharded / "results.latency.json").read_text())
    assert report["views_dropped"]["total"] > 0 and report["scaleout"]["mode"] == "in-process"
    assert len(_warning(sharded_err)) == 1 and _warning(sharded_err) == _warning(single_err)


@pytest.fixture(scope="module")
def bag_runs(dummy_export, small_recording, tmp_path_factory):
    """One scene converted to a bag (the least that shows what a sharded bag run reports), read with a
    topic YAML: one process, and --workers 2 on in-process workers; (single, sharded) as (results
    bytes, report)."""
    pytest.importorskip("rosbags")
    from sparc.runtime.apps.convert import convert
    from sparc.runtime.apps.scaleout import sharded as scaleout
    from sparc.runtime.engine.manifest import Manifest
    from sparc.runtime.io.nuscenes import NUSCENES_RADARS

    root = tmp_path_factory.mktemp("bag_runs")
    convert(small_recording, "v1.0-mini", root / "bag", scenes=["scene-0001"])  # 3 frames
    cams = Manifest.load(dummy_export).config.camera_names
    lines = ["cameras:", *(f"  {c}: /{c}/image_rect_compressed" for c in cams), "radars:"]
    lines += [f"  {r}: /{r}/points" for r in NUSCENES_RADARS]
    (root / "topics.yaml").write_text("\n".join(lines) + "\n")
    bag = ["--format", "rosbag2", "--topics", str(root / "topics.yaml")]
    single = _run(dummy_export, root / "bag", root / "single", *bag)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(scaleout, "LocalPool", _InProcessPool)
        sharded = _run(dummy_export, root / "bag", root / "sharded", *bag, "--workers", "2")
    return single, sharded


def test_sharded_bag_run_reads_the_topic_mapping_and_reports_as_one_process(bag_runs):
    (res1, rep1), (res2, rep2) = bag_runs
    assert res2 == res1 and _frames(rep2) == _frames(rep1) and len(rep1["frames"]) == 3
    assert rep1["data"] == rep2["data"] and rep2["data"]["version"] is None
    assert rep2["memory"] == rep1["memory"] and rep2["repeat"] == rep1["repeat"]
    assert set(rep1) - {"load"} <= set(rep2)  # every field of a single run's report (load: its own)
