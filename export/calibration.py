"""INT8 calibration data: the calibration set on disk and every calibration method's ranges from one pass.

`build_calibration_set` reads `frames` recorded frames spread over the scenes of a recording (the same
number of consecutive frames from each, through the runtime's own preprocessing:
sparc.export.frames.recording_frames), runs the torch FP32 chain over each scene (the decoder's memory
carried within a scene, reset at the next) and writes each graph's inputs of every frame to one .npz
file: the set is streamed from disk, one frame at a time, never held (64 tiny frames: 13 MB of camera
images each).

`activation_ranges` runs a graph over its calibration feeds with the tensors the quantiser may need as
extra outputs (in passes of at most CALIBRATION_PASS_MB per frame), and collects from them the ranges of
every method in CALIBRATION_METHODS: running min/max and an |x| histogram (both
percentiles and the entropy search read it), each frame folded in and dropped (ORT's own calibrators keep every
frame's intermediate tensors until the end). The ranges are written as ORT calibration cache files
that quantize_static reads instead of calibrating again: a sweep quantises many times, calibrates once.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx

from sparc.export.errors import ExportError
from sparc.spec import GRAPH_NAMES, graph_specs

# label -> (ORT CalibrationMethod name, percentile): every method tried per graph.
CALIBRATION_METHODS = {
    "MinMax": ("MinMax", None),
    "Percentile 99.99": ("Percentile", 99.99),
    "Percentile 99.999": ("Percentile", 99.999),
    "Entropy": ("Entropy", None),
}
PERCENTILE_BINS = 2048  # |x| histogram bins (ORT's Percentile default), the entropy search's too
ENTROPY_LEVELS = 128  # quantised levels the entropy search compares against (TensorRT's 128)
ENTROPY_CANDIDATES = 256  # thresholds the entropy search tries, evenly over the histogram's bins
# Extra outputs of one calibration pass, MB per frame: a graph's tensors are collected in passes of
# at most this size, so the calibration session never holds every activation of a frame at once.
CALIBRATION_PASS_MB = 512
DEFAULT_CALIBRATION_FRAMES = 64
# Scenes of the recording generated for calibration when the export has no --calibration-data.
GENERATED_SCENES = 4
GENERATED_SEED = 1  # not the validation recording's seed (0): calibration and validation frames differ


class CalibrationSetError(ExportError):
    """The calibration set cannot be built; the message names the recording and what it lacks."""


@dataclass
class CalibrationSet:
    """Per graph, one .npz of the graph's torch FP32 inputs per calibration frame (in `folder`)."""

    folder: Path
    frames: int
    description: str

    def feeds(self, graph: str) -> Iterator[dict[str, np.ndarray]]:
        """The graph's inputs frame by frame, read from disk as iterated."""
        for i in range(self.frames):
            with np.load(self.folder / graph / f"{i:05d}.npz") as z:
                yield {k: z[k] for k in z.files}


def build_calibration_set(
    model, dataroot: str | Path | None, frames: int, folder: Path, log: Callable[[str], None] = print
) -> CalibrationSet:
    """`frames` frames (at least; rounded up to whole scenes' shares) of `dataroot` (None: a generated
    recording of GENERATED_SCENES scenes), every graph's torch FP32 inputs written under `folder`."""
    if dataroot is None:
        from sparc.export.frames import generated_format
        from sparc.synth import make_recording

        dataroot = folder / "recording"
        per = math.ceil(frames / GENERATED_SCENES)
        fmt = generated_format(model.cfg)
        make_recording(dataroot, scenes=GENERATED_SCENES, frames=per, seed=GENERATED_SEED, format=fmt)
    return _write_set(model, Path(dataroot), frames, folder, log)


def _write_set(model, root: Path, frames: int, folder: Path, log) -> CalibrationSet:
    from sparc.export.cases import cases_from_chain
    from sparc.export.chains import run_chain
    from sparc.export.frames import FramesError, recording_frames, scene_count
    from sparc.reference import TorchReference

    scenes = scene_count(root)
    per = math.ceil(frames / scenes)
    specs = graph_specs(model.cfg, "fp32")
    run, written = TorchReference(model).run_graph, 0
    for scene in range(scenes):
        try:
            got, _ = recording_frames(model.cfg, root, per, scene=scene)
        except FramesError as e:
            raise CalibrationSetError(
                f"calibration: {e}; pass --calibration-frames at most {per * scene} or a longer recording"
            ) from e
        cases = cases_from_chain(model.cfg, run_chain(run, model.cfg, "fp32", got), got)
        for graph in GRAPH_NAMES:
            (folder / graph).mkdir(parents=True, exist_ok=True)
            for i, case in enumerate(cases[graph]):
                feeds = {
                    t.name: np.ascontiguousarray(case.inputs[t.name], t.dtype) for t in specs[graph].inputs
                }
                np.savez(folder / graph / f"{written + i:05d}.npz", **feeds)
        written += len(got)
    desc = f"{written} frames of {root}: {per} consecutive frames from each of its {scenes} scenes"
    log(f"int8 calibration set: {desc}")
    return CalibrationSet(folder, written, desc)


def activation_ranges(
    model: onnx.ModelProto,
    feeds: Iterable[dict[str, np.ndarray]] | Callable[[], Iterable[dict[str, np.ndarray]]],
    op_types: tuple[str, ...],
    folder: Path,
    pass_mb: float = CALIBRATION_PASS_MB,
) -> dict[str, Path]:
    """{method label: ORT calibration cache file} of `model`'s (standard-op form) float tensors next to
    `op_types` nodes. The tensors are split into passes of at most `pass_mb` per frame (a tensor larger
    than that gets a pass of its own); each pass runs the graph over the feeds with its tensors as extra
    outputs. `feeds`: a callable giving a fresh iterable per pass (streamed), or an iterable (held in
    memory when more than one pass needs it)."""
    from onnxruntime.quantization.calibrate import HistogramCollector

    inferred = onnx.shape_inference.infer_shapes(model)
    passes = _calibration_passes(inferred, op_types, pass_mb * 2**20)
    if callable(feeds):
        source = feeds
    else:
        held = list(feeds)
        source = lambda: iter(held)  # noqa: E731
    absolute = HistogramCollector("percentile", True, PERCENTILE_BINS, PERCENTILE_BINS, 99.999, "same")
    low: dict[str, np.ndarray] = {}
    high: dict[str, np.ndarray] = {}
    for names in passes:
        session = _augmented_session(inferred, names)
        for feed in source():
            outs = dict(zip(names, session.run(names, feed)))
            with contextlib.redirect_stdout(io.StringIO()):  # the collector prints every call
                absolute.collect({n: [v] for n, v in outs.items()})
            for n, v in outs.items():
                low[n] = np.minimum(low.get(n, np.inf), v.min()).astype(np.float32)
                high[n] = np.maximum(high.get(n, -np.inf), v.max()).astype(np.float32)
            del outs
        del session
    return _write_caches(folder, low, high, absolute.histogram_dict)


def _calibration_passes(model: onnx.ModelProto, op_types: tuple[str, ...], budget: float) -> list[list[str]]:
    """The float tensors (not initialisers) that `op_types` nodes read or write, the quantiser's
    selection (ORT's CalibraterBase.select_tensors_to_calibrate), in graph order, split into passes
    of at most `budget` bytes per frame by their inferred shapes. A size shape inference leaves unknown
    counts as a quarter of the budget (the decoder's: GroupedBagSum's gathered rows, 118 MB each on tiny)."""
    infos = {v.name: v for v in (*model.graph.value_info, *model.graph.output, *model.graph.input)}
    inits = {i.name for i in model.graph.initializer}
    floats = (onnx.TensorProto.FLOAT, onnx.TensorProto.FLOAT16)
    names: list[str] = []
    for node in model.graph.node:
        if node.op_type not in op_types:
            continue
        for t in (*node.input, *node.output):
            info = infos.get(t)
            if (
                info is not None
                and t not in inits
                and t not in names
                and info.type.tensor_type.elem_type in floats
            ):
                names.append(t)
    passes: list[list[str]] = [[]]
    used = 0.0
    for t in names:
        size = _tensor_bytes(infos[t], budget / 4)
        if passes[-1] and used + size > budget:
            passes.append([])
            used = 0.0
        passes[-1].append(t)
        used += size
    return [p for p in passes if p]


def _tensor_bytes(info: onnx.ValueInfoProto, unknown: float) -> float:
    """Bytes of one frame's tensor from its inferred shape; `unknown` when a dimension is not fixed."""
    dims = info.type.tensor_type.shape.dim
    if not dims and not info.type.tensor_type.HasField("shape"):
        return unknown
    if any(not d.HasField("dim_value") for d in dims):
        return unknown
    itemsize = 2 if info.type.tensor_type.elem_type == onnx.TensorProto.FLOAT16 else 4
    return float(itemsize * math.prod(d.dim_value for d in dims))


def _augmented_session(model: onnx.ModelProto, names: list[str]):
    """An ORT session of `model` with `names` as extra graph outputs: graph optimisations off (the
    tensors as the quantiser names them), no arena or memory pattern (a pass's memory freed after it)."""
    import onnxruntime as ort

    from sparc.export.chains import VALIDATION_THREADS

    out = onnx.ModelProto()
    out.CopyFrom(model)
    have = {o.name for o in out.graph.output}
    out.graph.output.extend(onnx.ValueInfoProto(name=n) for n in names if n not in have)
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    opts.enable_cpu_mem_arena = False
    opts.enable_mem_pattern = False
    opts.intra_op_num_threads = VALIDATION_THREADS
    opts.log_severity_level = 3
    return ort.InferenceSession(out.SerializeToString(), opts, providers=["CPUExecutionProvider"])


def percentile_threshold(hist: np.ndarray, edges: np.ndarray, percentile: float) -> float:
    """The |x| below which `percentile` % of the histogram's values lie (an upper bin edge)."""
    cdf = np.cumsum(hist) / max(float(hist.sum()), 1.0)
    return float(edges[min(int(np.searchsorted(cdf, percentile / 100.0)) + 1, len(edges) - 1)])


def entropy_threshold(hist: np.ndarray, edges: np.ndarray, levels: int = ENTROPY_LEVELS) -> float:
    """TensorRT-style entropy calibration on an |x| histogram: the threshold whose clipped
    distribution P (values beyond it folded into the last bin) is closest in KL divergence to Q, P
    quantised to `levels` levels and spread back over P's non-empty bins.

    The first bin (|x| under one bin width) is a level of its own in Q: zero is exact in the affine
    scheme, and a ReLU's exact zeros (often most of its values) land there. Merged into the first
    level with the bins beside it, that spike would be spread over them, and the search would clip to a
    few bins to keep it whole (a ReLU output that is 93% zeros: clipped to 6% of its range)."""
    hist = hist.astype(np.float64)
    n = len(hist)
    if n <= levels or hist.sum() == 0:
        return float(edges[-1])
    best, best_kl = float(edges[-1]), np.inf
    for i in np.unique(np.linspace(levels, n, ENTROPY_CANDIDATES).astype(int)):
        p = hist[:i].copy()  # (i,)
        p[-1] += hist[i:].sum()
        q = np.concatenate([hist[:1], _spread_levels(hist[1:i], levels - 1)])  # (i,)
        keep = p > 0
        pn, qn = p[keep] / p.sum(), q[keep] / max(q.sum(), 1e-30)
        kl = float(np.sum(pn * np.log(pn / np.maximum(qn, 1e-12))))
        if kl < best_kl:
            best, best_kl = float(edges[i]), kl
    return best


def _spread_levels(bins: np.ndarray, levels: int) -> np.ndarray:
    """`bins` quantised to `levels` equal runs of bins, each run's mass spread evenly over its non-empty
    bins (empty bins stay empty)."""
    level = np.arange(len(bins)) * levels // len(bins)  # (B,): the level of each bin
    full = bins > 0
    mass = np.bincount(level, weights=bins, minlength=levels)  # (levels,)
    count = np.bincount(level, weights=full, minlength=levels)  # (levels,)
    return np.where(full, mass[level] / np.maximum(count[level], 1), 0.0)


def _write_caches(folder: Path, low, high, hists: dict) -> dict[str, Path]:
    """One ORT calibration cache per method; a clipping method's |x| threshold T gives the range
    [max(min, -T), min(max, T)] (a non-negative tensor keeps its whole UINT8 range above zero)."""
    from onnxruntime.quantization.calibrate import (
        CalibrationMethod,
        TensorData,
        TensorsData,
        save_tensors_data,
    )

    out = {}
    for label, (method, percentile) in CALIBRATION_METHODS.items():
        data = {}
        for n in low:
            hist, edges = hists[n][0], hists[n][1]
            if method == "MinMax":
                t = np.inf
            elif method == "Percentile":
                t = percentile_threshold(hist, edges, percentile)
            else:
                t = entropy_threshold(hist, edges)
            lo, hi = np.maximum(low[n], -t), np.minimum(high[n], t)
            data[n] = TensorData(lowest=lo.astype(np.float32), highest=hi.astype(np.float32))
        path = folder / f"{label.replace(' ', '-')}.json"
        save_tensors_data(TensorsData(getattr(CalibrationMethod, method), data), path)
        out[label] = path
    return out
