"""Exporting one stage module of the model as one ONNX graph, named and typed as in sparc.spec.

The stage modules (`model.stage(graph)`, sparc.model) take their inputs in spec order and
return their outputs in spec order, so export wraps nothing: it traces the module with example
inputs built from the spec, routes the sparc ops to the `sparc` domain (sparc.export.ops), and checks
the result (interface equals the spec, onnx.checker full check, strict shape inference).
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings

import numpy as np
import onnx
import torch

from sparc.export import ops as sparc_onnx
from sparc.export.errors import ExportError
from sparc.export.ops import DEFAULT_OPSET
from sparc.ops.custom import custom_ops_enabled
from sparc.spec import GraphSpec

OPS_MODES = ("custom", "standard")
_ONNX_DTYPES = {
    "float32": onnx.TensorProto.FLOAT,
    "float16": onnx.TensorProto.FLOAT16,
    "uint8": onnx.TensorProto.UINT8,
    "bool": onnx.TensorProto.BOOL,
    "int64": onnx.TensorProto.INT64,
    "int32": onnx.TensorProto.INT32,
}
NP_OF_ONNX = {v: k for k, v in _ONNX_DTYPES.items()}


def example_arrays(spec: GraphSpec, seed: int = 0) -> dict[str, np.ndarray]:
    """Random arrays matching the spec (values only need the right shapes and dtypes for tracing)."""
    rng = np.random.default_rng(seed)
    out = {}
    for t in spec.inputs:
        if t.dtype == "uint8":
            out[t.name] = rng.integers(0, 256, t.shape, dtype=np.uint8)
        elif t.dtype == "bool":
            out[t.name] = rng.random(t.shape) < 0.5
        elif t.dtype in ("int64", "int32"):
            out[t.name] = rng.integers(0, 4, t.shape).astype(t.dtype)
        else:
            out[t.name] = rng.standard_normal(t.shape).astype(t.dtype)
    return out


def _tensors(spec: GraphSpec, arrays: dict[str, np.ndarray]) -> tuple[torch.Tensor, ...]:
    return tuple(torch.from_numpy(np.ascontiguousarray(arrays[t.name])) for t in spec.inputs)


def export_graph(
    module: torch.nn.Module,
    spec: GraphSpec,
    *,
    ops_mode: str = "custom",
    opset: int = DEFAULT_OPSET,
    arrays: dict[str, np.ndarray] | None = None,
    verbose: bool = False,
) -> onnx.ModelProto:
    """torch module -> checked ONNX model whose inputs/outputs are exactly `spec`'s (FP32 spec)."""
    if ops_mode not in OPS_MODES:
        raise ExportError(f"ops_mode={ops_mode!r}: use one of {OPS_MODES}")
    args = _tensors(spec, arrays if arrays is not None else example_arrays(spec))
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)  # "torchvision is not installed" etc.
    sink = io.StringIO()
    redirect = contextlib.nullcontext() if verbose else contextlib.redirect_stdout(sink)
    try:
        with torch.no_grad(), custom_ops_enabled(), redirect, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(
                module.eval(),
                args,
                dynamo=True,
                opset_version=opset,
                input_names=spec.input_names,
                output_names=spec.output_names,
                custom_translation_table=sparc_onnx.translation_table(),
                verbose=False,
                optimize=False,
            )
    except Exception as e:
        raise ExportError(
            f"{spec.name}: torch.onnx.export failed: {type(e).__name__}: {str(e)[:2000]}\n"
            f"(exporter log tail: {sink.getvalue()[-1000:]})"
        ) from e
    optimize(program.model)
    model = program.model_proto
    _name_nodes(model)
    sparc_onnx.attach_functions(model)
    if ops_mode == "standard":
        model = sparc_onnx.inline_sparc(model)
    model.graph.name = spec.name
    check_model(model, spec)
    return model


def optimize(model) -> None:
    """Constant folding, identity/unused-node removal, CSE, in place on an onnx_ir model.

    onnxscript's full optimizer adds pattern rewrites that take minutes on the decoder (measured:
    ~50 s of 52 s on the reduced tiny decoder) for ~4% fewer nodes; this pipeline takes ~1 s.
    """
    import onnx_ir as ir
    import onnx_ir.passes.common as cp
    from onnxscript.optimizer import _constant_folding as cf

    fold = cf.FoldConstantsPass(
        shape_inference=False, input_size_limit=8192, output_size_limit=262144, should_fold=lambda node: None
    )
    ir.passes.Sequential(
        ir.passes.PassManager(
            [fold, cp.IdentityEliminationPass(), cp.RemoveUnusedNodesPass()], steps=2, early_stop=True
        ),
        cp.RemoveUnusedNodesPass(),
        cp.LiftConstantsToInitializersPass(lift_all_constants=True, size_limit=0),
        cp.DeduplicateInitializersPass(),
        cp.CommonSubexpressionEliminationPass(),
        cp.OutputFixPass(),
        cp.NameFixPass(),
    )(model)


def _name_nodes(model: onnx.ModelProto) -> None:
    """Every node gets a unique name (the FP16 pass and the manifest refer to nodes by name)."""
    seen = set()
    for i, node in enumerate(model.graph.node):
        name = node.name or f"{node.op_type}_{i}"
        if name in seen:
            name = f"{name}_{i}"
        node.name = name
        seen.add(name)


def _value_signature(v: onnx.ValueInfoProto) -> tuple[str, tuple, str]:
    tt = v.type.tensor_type
    shape = tuple(d.dim_value if d.HasField("dim_value") else d.dim_param for d in tt.shape.dim)
    return v.name, shape, NP_OF_ONNX.get(tt.elem_type, f"onnx:{tt.elem_type}")


def interface_mismatches(model: onnx.ModelProto, spec: GraphSpec) -> list[str]:
    """Differences between the model's inputs/outputs and the spec's (names, order, shapes, dtypes)."""
    problems = []
    for side, values, tensors in (
        ("input", model.graph.input, spec.inputs),
        ("output", model.graph.output, spec.outputs),
    ):
        have = [_value_signature(v) for v in values]
        want = [(t.name, tuple(t.shape), t.dtype) for t in tensors]
        if have != want:
            missing = [w for w in want if w not in have]
            extra = [h for h in have if h not in want]
            problems.append(
                f"{side}s differ from sparc.spec: expected-but-missing {missing}, unexpected {extra}"
                if missing or extra
                else f"{side} order differs: {have}"
            )
    return problems


def check_model(model: onnx.ModelProto, spec: GraphSpec) -> None:
    """Interface == spec, onnx.checker (full check) and strict shape inference; ExportError if not."""
    problems = interface_mismatches(model, spec)
    if problems:
        raise ExportError(
            f"{spec.name}: " + "; ".join(problems) + " (the stage module's forward must take "
            "and return tensors in sparc.spec order with the declared shapes and dtypes)"
        )
    try:
        onnx.checker.check_model(model, full_check=True)
        onnx.shape_inference.infer_shapes(model, check_type=True, strict_mode=True, data_prop=True)
    except (onnx.checker.ValidationError, onnx.shape_inference.InferenceError) as e:
        raise ExportError(f"{spec.name}: the exported graph fails onnx.checker / shape inference: {e}") from e
