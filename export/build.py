"""The export's graphs: FP32 from the torch stages, FP16 with the measured FP32 nodes, static INT8 and the
FP32 radar shape buckets, each checked and written into the export's temporary folder."""

from __future__ import annotations

import time
from pathlib import Path

import onnx

from sparc.export import buckets as radar_buckets
from sparc.export import ops as sparc_onnx
from sparc.export.fp16 import chain_judge, choose_fp32_nodes
from sparc.export.graphs import check_model, export_graph
from sparc.export.options import ExportOptions, log_line
from sparc.export.precision import convert_to_fp16, kept_nodes_report
from sparc.export.saved_graphs import SavedGraphs
from sparc.runtime.procstats import peak_rss_mb
from sparc.spec import GRAPH_NAMES, check_radar_buckets, default_radar_buckets, graph_specs


def export_fp32(model, opts: ExportOptions, tmp: Path, log=log_line) -> dict[str, onnx.ModelProto]:
    """The three FP32 graphs of `model`, checked and written to tmp/fp32; their times go to opts.timings."""
    specs = graph_specs(model.cfg, "fp32")
    models = {}
    for i, graph in enumerate(GRAPH_NAMES):
        start = time.perf_counter()
        log(
            f"[{i + 1}/{len(GRAPH_NAMES)}] fp32 {graph}: exporting ({opts.ops_mode} ops, opset {opts.opset}) ..."
        )
        models[graph] = export_graph(
            model.stage(graph), specs[graph], ops_mode=opts.ops_mode, opset=opts.opset
        )
        save_graph(models[graph], tmp / "fp32" / f"{graph}.onnx")
        took = time.perf_counter() - start
        opts.timings[f"fp32/{graph}"] = round(took, 2)
        log(
            f"      {len(models[graph].graph.node)} nodes, sparc ops {sparc_onnx.used_ops(models[graph]) or '-'}, "
            f"{(tmp / 'fp32' / f'{graph}.onnx').stat().st_size / 1e6:.1f} MB, {took:.1f} s; checker and "
            f"shape inference passed"
        )
    return models


def save_graph(model: onnx.ModelProto, path: Path) -> None:
    """Writes `model` to `path`, creating its folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))


def export_fp16(models32, cfg, cases, tmp: Path, log=log_line, detail=None) -> dict[str, list[dict]]:
    """FP16 graphs with the measured FP32 nodes; returns {"kept": [...], "decisions": {...}}.
    `detail` gets each candidate group's measurement (default: `log`)."""
    s32, s16 = graph_specs(cfg, "fp32"), graph_specs(cfg, "fp16")
    kept, decisions, done = [], {}, {}  # done: {graph: its FP16 file}, the graphs chosen so far
    for i, graph in enumerate(GRAPH_NAMES):
        start = time.perf_counter()
        log(f"[{i + 1}/{len(GRAPH_NAMES)}] fp16 {graph}: measuring which nodes need FP32 ...")
        # judged as validation judges the FP16 chain: at detection level, on the FP16 graphs chosen before
        model32 = models32[graph]  # one read per graph (models32 may load from the files: SavedGraphs)
        decoder32 = model32 if graph == GRAPH_NAMES[-1] else models32[GRAPH_NAMES[-1]]
        judge = chain_judge(graph, cases, SavedGraphs(done), decoder32, s32, s16)
        keep, decisions[graph] = choose_fp32_nodes(
            model32, graph, s32[graph], s16[graph], cases[graph], detail or log, judge
        )
        del judge, decoder32  # the chain judge's cases and the decoder, before the next graph's
        m16 = convert_to_fp16(model32, s16[graph], set(keep))
        check_model(m16, s16[graph])
        save_graph(m16, done.setdefault(graph, tmp / "fp16" / f"{graph}.onnx"))
        kept += [{**k, "graph": graph} for k in kept_nodes_report(model32, keep)]
        log(
            f"      {len(keep)} of {len(model32.graph.node)} nodes kept FP32, "
            f"{time.perf_counter() - start:.1f} s; checker and shape inference passed"
        )
    return {"kept": kept, "decisions": decisions}


def export_int8(
    models32,
    cfg,
    cases,
    calibration,
    tmp: Path,
    log=log_line,
    detail=None,
    methods=None,
    qat: dict | None = None,
) -> dict[str, list[dict]]:
    """Static QDQ INT8 graphs (sparc.export.int8), calibrated on `calibration` (a
    sparc.export.calibration.CalibrationSet; with a QAT checkpoint's meta["qat"], its activation
    scales where it has them) and judged on the validation `cases`, trying the calibration `methods`
    (None: every one); returns {"kept": [...], "decisions": {...}, "calibration": description} as
    export_fp16."""
    import tempfile
    from dataclasses import asdict

    from sparc.export.calibration import CALIBRATION_METHODS
    from sparc.export.fp16 import Measurement, upstream_outputs
    from sparc.export.int8 import SCHEME, choose_int8
    from sparc.export.int8 import kept_nodes_report as int8_kept
    from sparc.export.int8 import measure as measure_int8

    s32, s8 = graph_specs(cfg, "fp32"), graph_specs(cfg, "int8")
    decoder = GRAPH_NAMES[-1]
    decoder32 = models32[decoder]  # read once: every upstream trial runs it (models32 may load from files)
    kept, decisions, done = [], {}, {}  # done: {graph: its INT8 file}, the graphs chosen so far
    for i, graph in enumerate(GRAPH_NAMES):
        start = time.perf_counter()
        log(f"[{i + 1}/{len(GRAPH_NAMES)}] int8 {graph}: calibrating, measuring what goes INT8 ...")
        # judged as validation judges the INT8 chain, at detection level: the decoder on the INT8 upstream
        # graphs' features, an upstream graph through the FP32 decoder on top of the INT8 graphs before it
        chosen = upstream_outputs(cases, SavedGraphs(done), s32)

        def trial(m8, graph=graph, chosen=chosen):
            if graph == decoder:
                return measure_int8(m8, decoder, s32[decoder], chosen)
            up = upstream_outputs(cases, {graph: m8}, s32, chosen)
            m = measure_int8(decoder32, decoder, s32[decoder], up)
            return Measurement(m.score, f"through the FP32 decoder: {m.worst}")

        with tempfile.TemporaryDirectory(prefix="sparc-ranges-") as cache:
            model32 = decoder32 if graph == decoder else models32[graph]
            m8, keep, decisions[graph] = choose_int8(
                model32,
                graph,
                s32[graph],
                lambda graph=graph: calibration.feeds(graph),
                Path(cache),
                trial,
                detail or log,
                tuple(methods) if methods else tuple(CALIBRATION_METHODS),
                qat,
            )
        check_model(m8, s8[graph])
        save_graph(m8, done.setdefault(graph, tmp / "int8" / f"{graph}.onnx"))
        kept += [{**k, "graph": graph} for k in int8_kept(model32, keep)]
        quantised = sum(n.op_type == "DequantizeLinear" for n in m8.graph.node)
        log(
            f"      {quantised} DequantizeLinear, {len(keep)} nodes kept FP32, calibrated on "
            f"{calibration.frames} frames, {time.perf_counter() - start:.1f} s, peak RSS so far "
            f"{peak_rss_mb():.0f} MB; checker and shape inference passed"
        )
    scheme = {**asdict(SCHEME), "format": "QDQ", "selection": "sparc.export.int8.qdq_nodes"}
    return {"kept": kept, "decisions": decisions, "calibration": calibration.description, "scheme": scheme}


def export_buckets(model, opts: ExportOptions, tmp: Path, log=log_line) -> dict:
    """The FP32 radar bucket graphs ({slots: {graph: model}}); their files go to opts.buckets."""
    cfg = model.cfg
    sizes = default_radar_buckets(cfg) if opts.radar_buckets is None else opts.radar_buckets
    sizes = check_radar_buckets(cfg, sizes)
    if not sizes:
        return {}
    log(f"radar buckets {list(sizes)} (full size {cfg.max_radar_points}): exporting ...")
    start = time.perf_counter()
    models = radar_buckets.export_fp32_buckets(model, sizes, opts.ops_mode, opts.opset, tmp, log)
    opts.timings["fp32/radar_buckets"] = round(time.perf_counter() - start, 2)
    if "fp32" in opts.precisions:
        opts.buckets["fp32"] = bucket_files("fp32", models)
    return models


def bucket_files(precision: str, models: dict) -> dict[int, dict[str, str]]:
    """{slots: {graph: file in the export}} of a precision's radar bucket graphs."""
    return {
        p: {g: radar_buckets.bucket_file(precision, p, g) for g in graphs} for p, graphs in models.items()
    }
