"""OpenVINO's side of one graph: the ONNX graph read (sparc ops inlined or converted), compiled for the
CPU with the runtime's settings, and run with spec-named, checked feeds (`OvGraph`). The backend
(openvino.py), the warm-up's timer (warmup.py) and validation use it; it knows nothing of plans.
"""

from __future__ import annotations

import numpy as np

from sparc.runtime.engine.backends.base import BackendError
from sparc.runtime.engine.backends.openvino_precision import weight_gemms_in_bf16, weight_gemms_only
from sparc.runtime.engine.backends.ort_sessions import GraphSession
from sparc.spec import GraphSpec

# "int8": the export's static QDQ INT8 graph (int8/), its non-quantised nodes in f32
OV_PRECISIONS = ("fp32", "bf16", "int8")
INFERENCE_PRECISION = {"fp32": "f32", "bf16": "bf16", "int8": "f32"}
# Subnormal floats are flushed to zero in these graphs (the decoder's softmaxes; as ONNX Runtime's
# sessions do, ort_sessions.DENORMAL_AS_ZERO). Not in the radar encoder: under denormals-as-zero,
# OpenVINO 2026.5.1's CPU plugin (AVX2) reads the condition of an integer Select as false everywhere
# (its boolean 1 is a subnormal float bit pattern), so the encoder's neighbour Where(found, index,
# own index) keeps only each point's own index and radar_feats come out up to 4 off.
DENORMALS_OPTIMIZATION = "CPU_DENORMALS_OPTIMIZATION"
FLUSH_DENORMAL_GRAPHS = ("fusion_decoder",)


def import_openvino():
    """The openvino module, or BackendError naming the extra to install."""
    try:
        import openvino
    except ImportError as e:
        raise BackendError(
            f"--backend openvino needs the openvino package ({e}); install the openvino extra "
            f"(pip install 'sparc-deploy[openvino]') or use --backend ort"
        ) from e
    return openvino


# sparc ops the native extension library runs as OpenVINO operations (sparc.runtime.engine.backends.native)
NATIVE_OPS = ("GroupedBagSum", "BilinearBagSum", "NeighbourAttention", "KNN", "ColumnTopK")
# sparc ops OpenVINO runs as its own operations without the library (frontend conversion extensions,
# `add_sparc_ops`); the other sparc ops are inlined to their standard-op bodies.
CONVERTED_OPS = ("GroupedBagSum",)
# sparc ops OpenVINO runs through another body the graph carries where it has no kernel of their own:
# BilinearBagSum as its corner rows into GroupedBagSum (the bag-sum kernel: 10 ms a decoder layer on tiny
# where the GridSample body takes ~40).
BODY_FOR_OPENVINO = {"BilinearBagSum": "BilinearBagSumCorners"}
# What runs each NATIVE_OPS op without the library (the report's word before the reason)
FALLBACK_FORM = {
    "GroupedBagSum": "EmbeddingBagPackedSum",
    "BilinearBagSum": "EmbeddingBagPackedSum",  # its corner body into the GroupedBagSum conversion
    "NeighbourAttention": "standard-op body",
    "KNN": "standard-op body",  # the distance matrix and its TopK
    "ColumnTopK": "standard-op body",
}


def _grouped_bag_sum(context):
    """sparc::GroupedBagSum(table [R, C], idx [B, S], weights [B, G, S]) as EmbeddingBagPackedSum over
    the group-major rows [G*R, C/G] (bags [B*G, S]): each sampled row is read where it lies, the
    [B, S, C] gathered rows are never written. R, C, G must be static (they are in every export)."""
    import openvino.opset13 as ops

    table, idx, weights = (context.get_input(i) for i in range(3))
    (r, c), (b, g, s) = table.get_partial_shape().to_shape(), weights.get_partial_shape().to_shape()
    d = c // g
    rows = ops.reshape(table, [r, g, d], False)  # (R, G, D)
    rows = ops.reshape(ops.transpose(rows, [1, 0, 2]), [g * r, d], False)  # (G*R, D)
    first = ops.constant(np.arange(g, dtype=np.int64).reshape(1, g, 1) * r)  # (1, G, 1)
    bags = ops.add(ops.unsqueeze(idx, [1]), first)  # (B, G, S)
    flat = ops.reshape(bags, [b * g, s], False)  # (B*G, S)
    sums = ops.embedding_bag_packed_sum(rows, flat, ops.reshape(weights, [b * g, s], False))  # (B*G, D)
    return [ops.reshape(sums, [b, c], False).output(0)]  # (B, C)


def add_sparc_ops(core, native: bool = True) -> str:
    """Registers the sparc ops OpenVINO runs as its own operations on `core` (once per Core): the
    NATIVE_OPS from the native extension library when `native` and it is built for this machine, else
    the CONVERTED_OPS' EmbeddingBagPackedSum conversion. Returns which, and why (`kept_ops` says which
    ops the reader keeps as nodes)."""
    from openvino.frontend.onnx import ConversionExtension

    from sparc.runtime.engine.backends.native import NativeStatus, openvino_kernels

    if getattr(core, "_sparc_ops", None):
        return core._sparc_ops
    status = openvino_kernels() if native else NativeStatus(None, "native kernels not asked for")
    if status.ok:
        try:
            core.add_extension(str(status.library))
        except Exception as e:  # a library OpenVINO cannot load (another build of OpenVINO): the fallback
            status = NativeStatus(None, f"OpenVINO could not load {status.library}: {e}")
    if not status.ok:
        core.add_extension(ConversionExtension("GroupedBagSum", "sparc", _grouped_bag_sum))
    core._sparc_kept = NATIVE_OPS if status.ok else CONVERTED_OPS
    core._sparc_ops_build = status.library.parent.name if status.ok else ""  # the build's cache key
    core._sparc_ran = {  # per op, what runs it and why (the backend's report)
        op: status.describe() if status.ok else f"{FALLBACK_FORM[op]} ({status.describe()})"
        for op in NATIVE_OPS
    }
    core._sparc_ops = status.describe() if status.ok else f"EmbeddingBagPackedSum ({status.describe()})"
    return core._sparc_ops


def kept_ops(core) -> tuple[str, ...]:
    """The sparc ops `core` runs as OpenVINO operations (after `add_sparc_ops`); the reader inlines the
    others or gives them their BODY_FOR_OPENVINO body."""
    return getattr(core, "_sparc_kept", CONVERTED_OPS)


def read_graph(core, path, native: bool = True):
    """An ov.Model of an ONNX file: the sparc ops `core` has operations for (`add_sparc_ops`, the native
    kernels unless `native` is False) stay nodes, the others take their OpenVINO body or are inlined to
    their standard-op bodies first."""
    import onnx
    import onnx.inliner

    proto = onnx.load(str(path))
    if not proto.functions and all(n.domain in ("", "ai.onnx") for n in proto.graph.node):
        return core.read_model(str(path))
    add_sparc_ops(core, native)
    kept = kept_ops(core)
    use_openvino_bodies(proto, path, kept)
    inline = [(f.domain, f.name) for f in proto.functions if f.name not in kept]
    proto = onnx.inliner.inline_selected_functions(proto, inline, exclude=False)
    left = {n.domain for n in proto.graph.node} - {"", "ai.onnx"}
    if left - {"sparc"} or {n.op_type for n in proto.graph.node if n.domain == "sparc"} - set(kept):
        raise BackendError(f"{path}: nodes of domains {sorted(left)} have no standard-op body for OpenVINO")
    return core.read_model(proto.SerializeToString())


def use_openvino_bodies(proto, path, kept: tuple[str, ...] = CONVERTED_OPS) -> None:
    """Points every node of a BODY_FOR_OPENVINO op that is not `kept` (an OpenVINO operation of its own)
    at the body OpenVINO runs (in place)."""
    have = {f.name for f in proto.functions if f.domain == "sparc"}
    for node in proto.graph.node:
        body = BODY_FOR_OPENVINO.get(node.op_type) if node.domain == "sparc" else None
        if body is None or node.op_type in kept:
            continue
        if body not in have:
            raise BackendError(f"{path}: node {node.name!r} ({node.op_type}) has no {body} body for OpenVINO")
        node.op_type = body


def compile_config(precision: str, threads: int, graph: str = "") -> dict:
    """The CPU plugin's settings for one graph (`graph`: its name; subnormals are flushed only in
    FLUSH_DENORMAL_GRAPHS; a WEIGHT_GEMMS_ONLY graph's bf16 is in its model, so it takes the f32 hint)."""
    hint = "f32" if weight_gemms_only(graph, precision) else INFERENCE_PRECISION[precision]
    return {
        "INFERENCE_NUM_THREADS": int(threads),
        "NUM_STREAMS": 1,
        "PERFORMANCE_HINT": "LATENCY",
        "INFERENCE_PRECISION_HINT": hint,
        DENORMALS_OPTIMIZATION: graph in FLUSH_DENORMAL_GRAPHS,
    }


def compile_graph(core, path, graph: str, precision: str, threads: int):
    """`graph`'s ONNX file read (`read_graph`) and compiled for the CPU at OpenVINO `precision`: at bf16
    a WEIGHT_GEMMS_ONLY graph gets its weight GEMMs in bf16 and the rest in f32
    (`openvino_precision`), any other graph the bf16 hint."""
    model = read_graph(core, path)
    if weight_gemms_only(graph, precision):
        weight_gemms_in_bf16(model)
    return core.compile_model(model, "CPU", compile_config(precision, threads, graph))


def infer(request, feeds: dict[str, np.ndarray]) -> None:
    """One inference of `request` on its compiled model's own stream thread (start_async + wait).

    The CPU plugin sets a graph's flush-to-zero / denormals-as-zero mode (DENORMALS_OPTIMIZATION) on
    the thread that compiles it and on the stream thread that builds its graph, and never at inference:
    a synchronous `infer()` runs on the calling thread, in the mode that thread had at the compiled
    model's first inference, i.e. whatever the last `compile_model` or ONNX Runtime session
    (session.set_denormal_as_zero) left there. A load-time check, run right after its own compile,
    passes; a graph first run after another's compile need not. On its stream thread every graph runs
    in its own mode, whatever was compiled or opened since."""
    request.start_async(feeds)
    request.wait()


class OvGraph:
    """One graph compiled for the CPU with its own infer request; spec-named, checked feeds/outputs."""

    def __init__(self, core, path, graph: str, spec: GraphSpec, precision: str, threads: int):
        if precision not in OV_PRECISIONS:
            raise BackendError(f"{graph}: OpenVINO precision {precision!r}: use one of {OV_PRECISIONS}")
        self.graph, self.spec, self.precision, self.threads = graph, spec, precision, threads
        try:
            self.compiled = compile_graph(core, path, graph, precision, threads)
        except BackendError:
            raise
        except Exception as e:  # OpenVINO raises RuntimeError subclasses of its own
            raise BackendError(f"{graph} ({precision}): OpenVINO could not compile {path}: {e}") from e
        names = {n for o in self.compiled.outputs for n in o.get_names()}
        missing = [n for n in spec.output_names if n not in names]
        if missing:
            raise BackendError(f"{graph}: the compiled model lacks outputs {missing}; re-export")
        self.request = self.compiled.create_infer_request()

    check_feeds = GraphSession.check_feeds  # the same checks (and messages) as ONNX Runtime's sessions

    def run(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        infer(self.request, self.check_feeds(feeds))
        return {
            t.name: np.array(self.request.get_tensor(t.name).data, dtype=t.dtype, copy=True)
            for t in self.spec.outputs
        }
