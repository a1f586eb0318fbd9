"""The `sparc` ONNX domain: one node per custom op, with its standard-ONNX decomposition attached.

Export path: the model runs with `sparc.ops.custom.custom_ops_enabled()`, so torch.export keeps
`torch.ops.sparc.*` as single nodes; `translation_table()` turns each into one ONNX node
`sparc::KNN` / `sparc::ColumnTopK` / `sparc::TopKGather` (attributes k, row_divisor) /
`sparc::GroupedBagSum`.
`attach_functions` then adds, for every sparc op the graph uses, a model-local FunctionProto of the
same domain and name whose body is the standard decomposition below. ONNX Runtime runs a registered
native kernel for such a node when there is one (runtime/engine/backends/custom_ops.py) and inlines the function when
there is not, so a custom-mode graph always runs. `inline_sparc` produces the standard-mode graph
(standard domains only) by inlining those same bodies, so both modes compute the same thing.

The bodies follow sparc.ops.* (the reference semantics) step by step; gathers use Gather on
flattened indices. They are type-polymorphic where the reference is (FP16 inputs work).
"""

from __future__ import annotations

import onnx
import onnx.inliner
import onnxscript
from onnx.defs import OpSchema
from onnxscript import BOOL, INT64, values
from onnxscript import opset18 as op

DOMAIN = "sparc"
DOMAIN_VERSION = 1
DEFAULT_OPSET = 18  # the standard ONNX opset graphs are exported at (sparc-export --opset)
SPARC = values.Opset(DOMAIN, DOMAIN_VERSION)

INVALID = 1e10  # sparc.ops.knn.INVALID_DISTANCE
HALF_INVALID = 5e9  # INVALID * 0.5: the validity threshold of the reference


# --- standard decompositions (function bodies) --------------------------------------------------
@onnxscript.script(opset=SPARC, default_opset=op)
def KNN(query, keys, key_valid, k: int) -> tuple[INT64, BOOL]:
    """k nearest valid keys (squared Euclidean distance in float32, as the reference)."""
    q = op.Cast(query, to=onnx.TensorProto.FLOAT)  # (Q, 3)
    kk = op.Cast(keys, to=onnx.TensorProto.FLOAT)  # (K, 3)
    qn = op.ReduceSum(q * q, op.Constant(value_ints=[-1]), keepdims=1)  # (Q, 1)
    kn = op.ReduceSum(kk * kk, op.Constant(value_ints=[-1]), keepdims=0)  # (K,)
    cross = op.MatMul(q, op.Transpose(kk, perm=[1, 0]))  # (Q, K)
    d2 = qn - op.Constant(value_float=2.0) * cross + op.Unsqueeze(kn, op.Constant(value_ints=[0]))
    d2 = op.Max(d2, op.Constant(value_float=0.0))
    valid = op.Unsqueeze(key_valid, op.Constant(value_ints=[0]))  # (1, K)
    d2 = op.Where(valid, d2, op.Constant(value_float=INVALID))
    kt = op.Reshape(op.Constant(value_int=k), op.Constant(value_ints=[1]))
    dist, idx = op.TopK(d2, kt, axis=1, largest=0, sorted=1)  # (Q, k)
    nbr_valid = op.Less(dist, op.Constant(value_float=HALF_INVALID))
    return idx, nbr_valid


@onnxscript.script(opset=SPARC, default_opset=op)
def ColumnTopK(u, valid, centers, k: int) -> tuple[INT64, BOOL]:
    """Per view and image column the k valid points nearest the column centre."""
    uu = op.Unsqueeze(u, op.Constant(value_ints=[1]))  # (N, 1, P)
    cc = op.Unsqueeze(centers, op.Constant(value_ints=[0, 2]))  # (1, W, 1)
    dist = op.Abs(uu - cc)  # (N, W, P)
    vv = op.Unsqueeze(valid, op.Constant(value_ints=[1]))  # (N, 1, P)
    dist = op.Where(vv, dist, op.CastLike(op.Constant(value_float=INVALID), dist))
    kt = op.Reshape(op.Constant(value_int=k), op.Constant(value_ints=[1]))
    d, idx = op.TopK(dist, kt, axis=2, largest=0, sorted=1)  # (N, W, k)
    sel_valid = op.Less(d, op.CastLike(op.Constant(value_float=HALF_INVALID), d))
    return idx, sel_valid


@onnxscript.script(opset=SPARC, default_opset=op)
def TopKGather(scores, table, k: int, row_divisor: int):
    """The k largest scores, their indices, and table[idx // row_divisor] (one flat Gather)."""
    kt = op.Reshape(op.Constant(value_int=k), op.Constant(value_ints=[1]))
    top, idx = op.TopK(scores, kt, axis=0, largest=1, sorted=1)  # (k,)
    rows_idx = op.Div(idx, op.Constant(value_int=row_divisor))  # non-negative: Div == floor
    rows = op.Gather(table, rows_idx, axis=0)  # (k, *F)
    return top, idx, rows


@onnxscript.script(opset=SPARC, default_opset=op)
def GroupedBagSum(table, idx, weights):
    """Per group of C/G channels, the weights' sum of the rows idx selects: out[b, g] = sum_s
    weights[b, g, s] * table[idx[b, s], g]. Gathered group-major (rows of D = C/G channels), so the
    MatMul does each group's work once (one MatMul over all groups does it G times; measured on ONNX
    Runtime at tiny's shapes: 40 vs 42 ms, the same bytes gathered)."""
    r = op.Shape(table, start=0, end=1)  # [R]
    c = op.Shape(table, start=1, end=2)  # [C]
    g = op.Shape(weights, start=1, end=2)  # [G]
    d = op.Div(c, g)  # [D]
    rows = op.Transpose(op.Reshape(table, op.Concat(r, g, d, axis=0)), perm=[1, 0, 2])  # (G, R, D)
    rows = op.Reshape(rows, op.Concat(op.Constant(value_ints=[-1]), d, axis=0))  # (G*R, D)
    one = op.Constant(value_int=1)
    first = op.Range(op.Constant(value_int=0), op.Squeeze(g), one) * op.Squeeze(
        r
    )  # (G,): group g's first row
    bags = op.Unsqueeze(idx, op.Constant(value_ints=[1])) + op.Unsqueeze(
        first, op.Constant(value_ints=[0, 2])
    )
    feats = op.Gather(rows, bags, axis=0)  # (B, G, S, D)
    w = op.Unsqueeze(op.CastLike(weights, table), op.Constant(value_ints=[2]))  # (B, G, 1, S)
    out = op.MatMul(w, feats)  # (B, G, 1, D)
    return op.Reshape(out, op.Concat(op.Shape(idx, start=0, end=1), c, axis=0))  # (B, C)


FUNCTIONS = {"KNN": KNN, "ColumnTopK": ColumnTopK, "TopKGather": TopKGather, "GroupedBagSum": GroupedBagSum}
OP_NAMES = tuple(FUNCTIONS)


# --- schemas (not registered globally: the checker and shape inference use the local functions) -
def _schema(name: str, inputs, outputs, constraints, attrs) -> OpSchema:
    P = OpSchema.FormalParameter
    return OpSchema(
        name,
        DOMAIN,
        DOMAIN_VERSION,
        doc=FUNCTIONS[name].__doc__ or name,
        inputs=[P(n, t) for n, t in inputs],
        outputs=[P(n, t) for n, t in outputs],
        type_constraints=[(t, types, "") for t, types in constraints],
        attributes=[OpSchema.Attribute(a, OpSchema.AttrType.INT, a) for a in attrs],
    )


_FLOATS = ["tensor(float)", "tensor(float16)", "tensor(bfloat16)", "tensor(double)"]
_ANY = _FLOATS + ["tensor(int64)", "tensor(int32)", "tensor(bool)", "tensor(uint8)"]
SCHEMAS = {
    "KNN": _schema(
        "KNN",
        [("query", "T"), ("keys", "T"), ("key_valid", "B")],
        [("idx", "I"), ("nbr_valid", "B")],
        [("T", _FLOATS), ("B", ["tensor(bool)"]), ("I", ["tensor(int64)"])],
        ["k"],
    ),
    "ColumnTopK": _schema(
        "ColumnTopK",
        [("u", "T"), ("valid", "B"), ("centers", "T")],
        [("idx", "I"), ("sel_valid", "B")],
        [("T", _FLOATS), ("B", ["tensor(bool)"]), ("I", ["tensor(int64)"])],
        ["k"],
    ),
    "TopKGather": _schema(
        "TopKGather",
        [("scores", "T"), ("table", "V")],
        [("top_scores", "T"), ("top_idx", "I"), ("rows", "V")],
        [("T", _FLOATS), ("V", _ANY), ("I", ["tensor(int64)"])],
        ["k", "row_divisor"],
    ),
    "GroupedBagSum": _schema(
        "GroupedBagSum",
        [("table", "T"), ("idx", "I"), ("weights", "T")],
        [("out", "T")],
        [("T", _FLOATS), ("I", ["tensor(int64)"])],
        [],
    ),
}
_OPS = {name: values.Op(SPARC, name, op_schema=schema) for name, schema in SCHEMAS.items()}


# --- torch -> ONNX translation ------------------------------------------------------------------
def _knn_translation(query, keys, key_valid, k: int):
    return _OPS["KNN"](query, keys, key_valid, k=k)


def _column_topk_translation(u, valid, centers, k: int):
    return _OPS["ColumnTopK"](u, valid, centers, k=k)


def _topk_gather_translation(scores, table, k: int, row_divisor: int = 1):
    return _OPS["TopKGather"](scores, table, k=k, row_divisor=row_divisor)


def _grouped_bag_sum_translation(table, idx, weights):
    return _OPS["GroupedBagSum"](table, idx, weights)


def translation_table() -> dict:
    """custom_translation_table for torch.onnx.export: torch.ops.sparc.* -> one sparc-domain node."""
    import torch

    import sparc.ops.custom  # noqa: F401  (registers torch.ops.sparc.*)

    return {
        torch.ops.sparc.knn.default: _knn_translation,
        torch.ops.sparc.column_topk.default: _column_topk_translation,
        torch.ops.sparc.topk_gather.default: _topk_gather_translation,
        torch.ops.sparc.grouped_bag_sum.default: _grouped_bag_sum_translation,
    }


# --- graph post-processing ----------------------------------------------------------------------
def used_ops(model: onnx.ModelProto) -> list[str]:
    """Names of the sparc ops that nodes of the main graph use, in first-use order."""
    seen = []
    for node in model.graph.node:
        if node.domain == DOMAIN and node.op_type not in seen:
            seen.append(node.op_type)
    return seen


def _default_opset(model: onnx.ModelProto) -> int:
    return next(o.version for o in model.opset_import if o.domain in ("", "ai.onnx"))


def function_proto(name: str, opset: int) -> onnx.FunctionProto:
    """The FunctionProto of one sparc op, importing the standard domain at the model's opset."""
    fn = FUNCTIONS[name].to_function_proto()
    del fn.opset_import[:]
    fn.opset_import.add(domain="", version=opset)
    return fn


def attach_functions(model: onnx.ModelProto) -> list[str]:
    """Adds the model-local function of every sparc op the graph uses; returns their names."""
    unknown = [n.op_type for n in model.graph.node if n.domain == DOMAIN and n.op_type not in FUNCTIONS]
    if unknown:
        raise ValueError(f"sparc-domain nodes without a decomposition: {sorted(set(unknown))}")
    opset = _default_opset(model)
    have = {(f.domain, f.name) for f in model.functions}
    names = used_ops(model)
    for name in names:
        if (DOMAIN, name) not in have:
            model.functions.append(function_proto(name, opset))
    if names and not any(o.domain == DOMAIN for o in model.opset_import):
        model.opset_import.add(domain=DOMAIN, version=DOMAIN_VERSION)
    return names


def inline_sparc(model: onnx.ModelProto) -> onnx.ModelProto:
    """The standard-mode graph: every sparc node replaced by its function body; no sparc domain left."""
    attach_functions(model)
    out = onnx.inliner.inline_selected_functions(model, [(DOMAIN, n) for n in OP_NAMES], exclude=False)
    keep = [f for f in out.functions if f.domain != DOMAIN]
    del out.functions[:]
    out.functions.extend(keep)
    opsets = [o for o in out.opset_import if o.domain != DOMAIN]
    del out.opset_import[:]
    out.opset_import.extend(opsets)
    return out


def grouped_bag_sum_model(
    rows: int,
    channels: int,
    bags: int,
    groups: int,
    samples: int,
    idx_type: int = onnx.TensorProto.INT64,
    opset: int = DEFAULT_OPSET,
) -> onnx.ModelProto:
    """One sparc::GroupedBagSum node with its model-local function body, as the export writes it (for
    the kernels' tests and benchmark): table (rows, channels) FP32, idx (bags, samples) of `idx_type`,
    weights (bags, groups, samples) FP32 -> out (bags, channels) FP32."""
    from onnx import helper

    node = helper.make_node("GroupedBagSum", ["table", "idx", "weights"], ["out"], domain=DOMAIN)
    graph = helper.make_graph(
        [node],
        "bag_sum",
        [
            helper.make_tensor_value_info("table", onnx.TensorProto.FLOAT, [rows, channels]),
            helper.make_tensor_value_info("idx", idx_type, [bags, samples]),
            helper.make_tensor_value_info("weights", onnx.TensorProto.FLOAT, [bags, groups, samples]),
        ],
        [helper.make_tensor_value_info("out", onnx.TensorProto.FLOAT, [bags, channels])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    attach_functions(model)
    onnx.checker.check_model(model)
    return model


def domains(model: onnx.ModelProto) -> set[str]:
    """Domains of all nodes of the graph and its functions ('' = the standard ONNX domain)."""
    found = {n.domain for n in model.graph.node}
    for f in model.functions:
        found |= {n.domain for n in f.node} | {f.domain}
    return found
