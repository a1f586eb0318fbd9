"""The `sparc` ONNX domain: one node per custom op, with its standard-ONNX decomposition attached.

Export path: the model runs with `sparc.ops.custom.custom_ops_enabled()`, so torch.export keeps
`torch.ops.sparc.*` as single nodes; `translation_table()` turns each into one ONNX node
`sparc::KNN` / `sparc::ColumnTopK` / `sparc::TopKGather` (attributes k, row_divisor) /
`sparc::GroupedBagSum` / `sparc::BilinearBagSum` / `sparc::NeighbourAttention` (attribute heads).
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
MASKED_LOGIT = -1.0e4  # sparc.modules.embeddings.MASKED_LOGIT: the logit of a masked softmax entry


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


@onnxscript.script(opset=SPARC, default_opset=op)
def BilinearBagSum(table, uv, view, weights, offset: int, height: int, width: int, cams: int):
    """Per group of C/G channels, the weights' sum of bilinear samples of one level (sparc.ops.
    bilinear_bag_sum): one GridSample over the level's `cams` column-major maps stacked into one image
    whose rows are x and columns y, a zero row after each view, so a sample reads only its own view and
    a corner off the map reads zero. Nothing of [B, 4S, C] is gathered (benchmarks/measurements.md)."""
    n, h, w = op.Constant(value_int=cams), op.Constant(value_int=height), op.Constant(value_int=width)
    first = op.Constant(value_int=offset)
    one = op.Constant(value_ints=[1])
    c = op.Shape(table, start=1, end=2)  # [C]
    rows = op.Slice(
        table, op.Reshape(first, one), op.Reshape(first + n * h * w, one), op.Constant(value_ints=[0])
    )
    sizes = op.Concat(op.Reshape(n, one), op.Reshape(w, one), op.Reshape(h, one), c, axis=0)
    maps = op.Reshape(rows, sizes)  # (N, W, H, C): rows (view, x, y)
    maps = op.Pad(maps, op.Constant(value_ints=[0, 0, 0, 0, 0, 1, 0, 0]))  # (N, W+1, H, C)
    tall = op.Reshape(
        n * (w + op.Constant(value_int=1)), one
    )  # [N*(W+1)]; no literal: a CastLike ORT cannot fold
    # channels first by moving one axis (ONNX Runtime's fast transpose), then the views stacked
    maps = op.Reshape(
        op.Transpose(maps, perm=[3, 0, 1, 2]), op.Concat(one, c, tall, op.Reshape(h, one), axis=0)
    )
    maps = op.Cast(maps, to=onnx.TensorProto.FLOAT)  # (1, C, N*(W+1), H)
    uvf = op.Cast(uv, to=onnx.TensorProto.FLOAT)  # (B, S, 2)
    hf, wf, nf = (
        op.Cast(h, to=onnx.TensorProto.FLOAT),
        op.Cast(w, to=onnx.TensorProto.FLOAT),
        op.Cast(n, to=onnx.TensorProto.FLOAT),
    )
    half, unit, two = op.Constant(value_float=0.5), op.Constant(value_float=1.0), op.Constant(value_float=2.0)
    # pixels of the view, clipped to one step outside it (still zero there; x stays in its own view)
    x = op.Clip(op.Gather(uvf, 0, axis=2) * wf - half, op.Constant(value_float=-1.0), wf)  # (B, S)
    y = op.Clip(op.Gather(uvf, 1, axis=2) * hf - half, op.Constant(value_float=-1.0), hf)  # (B, S)
    x = op.Cast(view, to=onnx.TensorProto.FLOAT) * (wf + unit) + x  # the stacked image's row
    g_col = (two * y + unit) / hf - unit  # align_corners=False: pixel p of n <-> (2p + 1) / n - 1
    g_row = (two * x + unit) / (nf * (wf + unit)) - unit
    last = op.Constant(value_ints=[-1])
    grid = op.Concat(op.Unsqueeze(g_col, last), op.Unsqueeze(g_row, last), axis=-1)  # (B, S, 2)
    grid = op.Reshape(grid, op.Constant(value_ints=[1, 1, -1, 2]))  # (1, 1, B*S, 2)
    sampled = op.GridSample(
        maps, grid, mode="bilinear", padding_mode="zeros", align_corners=0
    )  # (1, C, 1, B*S)
    b, g, s = (
        op.Shape(weights, start=0, end=1),
        op.Shape(weights, start=1, end=2),
        op.Shape(weights, start=2, end=3),
    )
    sampled = op.Reshape(sampled, op.Concat(g, op.Div(c, g), b, s, axis=0))  # (G, D, B, S)
    wt = op.Unsqueeze(op.Transpose(op.CastLike(weights, sampled), perm=[1, 0, 2]), one)  # (G, 1, B, S)
    out = op.ReduceSum(sampled * wt, last, keepdims=0)  # (G, D, B)
    return op.CastLike(op.Transpose(op.Reshape(out, op.Concat(c, b, axis=0)), perm=[1, 0]), table)  # (B, C)


@onnxscript.script(opset=SPARC, default_opset=op)
def BilinearBagSumCorners(table, uv, view, weights, offset: int, height: int, width: int, cams: int):
    """BilinearBagSum as the reference computes it: the four corners' rows and weights
    (sparc.ops.bilinear_bag_sum.bilinear_corners) into one GroupedBagSum. Not the node's own body: the
    OpenVINO reader puts it in place of BilinearBagSum, so the corner rows reach its bag-sum kernel."""
    h, w = op.Constant(value_int=height), op.Constant(value_int=width)
    hf, wf = op.Cast(h, to=onnx.TensorProto.FLOAT), op.Cast(w, to=onnx.TensorProto.FLOAT)
    uvf = op.Cast(uv, to=onnx.TensorProto.FLOAT)  # (B, S, 2)
    half, unit, zero = (
        op.Constant(value_float=0.5),
        op.Constant(value_float=1.0),
        op.Constant(value_float=0.0),
    )
    far = op.Constant(value_float=-2.0)
    x = op.Clip(op.Gather(uvf, 0, axis=2) * wf - half, far, wf + unit)  # (B, S): far outside stays zero
    y = op.Clip(op.Gather(uvf, 1, axis=2) * hf - half, far, hf + unit)
    x0, y0 = op.Floor(x), op.Floor(y)
    fx, fy = x - x0, y - y0
    last = op.Constant(value_ints=[-1])
    xs = op.Concat(
        op.Unsqueeze(x0, last),
        op.Unsqueeze(x0 + unit, last),
        op.Unsqueeze(x0, last),
        op.Unsqueeze(x0 + unit, last),
        axis=-1,
    )
    ys = op.Concat(
        op.Unsqueeze(y0, last),
        op.Unsqueeze(y0, last),
        op.Unsqueeze(y0 + unit, last),
        op.Unsqueeze(y0 + unit, last),
        axis=-1,
    )
    gx, gy = unit - fx, unit - fy
    wts = op.Concat(
        op.Unsqueeze(gx * gy, last),
        op.Unsqueeze(fx * gy, last),
        op.Unsqueeze(gx * fy, last),
        op.Unsqueeze(fx * fy, last),
        axis=-1,
    )
    inside = op.And(op.And(xs >= zero, xs <= wf - unit), op.And(ys >= zero, ys <= hf - unit))  # (B, S, 4)
    xi = op.Cast(op.Clip(xs, zero, wf - unit), to=onnx.TensorProto.INT64)
    yi = op.Cast(op.Clip(ys, zero, hf - unit), to=onnx.TensorProto.INT64)
    idx = op.Constant(value_int=offset) + op.Unsqueeze(view, last) * (h * w) + xi * h + yi  # (B, S, 4)
    bil = op.Where(inside, wts, zero)  # (B, S, 4)
    wgt = op.Unsqueeze(op.Cast(weights, to=onnx.TensorProto.FLOAT), last) * op.Unsqueeze(
        bil, op.Constant(value_ints=[1])
    )
    b, g = op.Shape(weights, start=0, end=1), op.Shape(weights, start=1, end=2)
    idx = op.Reshape(idx, op.Concat(b, last, axis=0))  # (B, 4S)
    wgt = op.Reshape(op.CastLike(wgt, table), op.Concat(b, g, last, axis=0))  # (B, G, 4S)
    return GroupedBagSum(table, idx, wgt)


@onnxscript.script(opset=SPARC, default_opset=op)
def NeighbourAttention(q, keys, vals, nbr_idx, nbr_valid, heads: int):
    """Multi-head attention of each query over its k neighbours' rows (sparc.ops.neighbour_attention):
    the tables split into heads before one Gather each, per head a MatMul of the query with its
    gathered keys and one of the float32 masked softmax with the gathered values."""
    hh = op.Reshape(op.Constant(value_int=heads), op.Constant(value_ints=[1]))  # [H]
    one, rest = op.Constant(value_ints=[1]), op.Constant(value_ints=[-1])
    nq, c = op.Shape(q, start=0, end=1), op.Shape(q, start=1, end=2)  # [Q], [C]
    dh = op.Div(c, hh)  # [dh]
    grid = op.Concat(hh, nq, op.Shape(nbr_idx, start=1, end=2), dh, axis=0)  # [H, Q, k, dh]
    flat = op.Reshape(nbr_idx, rest)  # (Q*k,)
    kt = op.Transpose(op.Reshape(keys, op.Concat(rest, hh, dh, axis=0)), perm=[1, 0, 2])  # (H, R, dh)
    vt = op.Transpose(op.Reshape(vals, op.Concat(rest, hh, dh, axis=0)), perm=[1, 0, 2])  # (H, R, dh)
    kg = op.Reshape(op.Gather(kt, flat, axis=1), grid)  # (H, Q, k, dh)
    vg = op.Reshape(op.Gather(vt, flat, axis=1), grid)  # (H, Q, k, dh)
    qh = op.Transpose(op.Reshape(q, op.Concat(nq, hh, one, dh, axis=0)), perm=[1, 0, 2, 3])  # (H, Q, 1, dh)
    logits = op.Cast(op.MatMul(qh, op.Transpose(kg, perm=[0, 1, 3, 2])), to=onnx.TensorProto.FLOAT)
    valid = op.Unsqueeze(nbr_valid, op.Constant(value_ints=[0, 2]))  # (1, Q, 1, k)
    x = op.Where(valid, logits, op.Constant(value_float=MASKED_LOGIT))  # (H, Q, 1, k)
    w = op.Softmax(x, axis=-1) * op.Cast(valid, to=onnx.TensorProto.FLOAT)  # (H, Q, 1, k)
    out = op.MatMul(op.CastLike(w, vg), vg)  # (H, Q, 1, dh)
    return op.Reshape(op.Transpose(out, perm=[1, 0, 2, 3]), op.Concat(nq, c, axis=0))  # (Q, C)


FUNCTIONS = {
    "KNN": KNN,
    "ColumnTopK": ColumnTopK,
    "TopKGather": TopKGather,
    "GroupedBagSum": GroupedBagSum,
    "BilinearBagSum": BilinearBagSum,
    "BilinearBagSumCorners": BilinearBagSumCorners,
    "NeighbourAttention": NeighbourAttention,
}
# Functions a graph carries beside an op's own body (BilinearBagSum: the corner form OpenVINO runs).
COMPANIONS = {"BilinearBagSum": ("BilinearBagSumCorners", "GroupedBagSum")}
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
    "BilinearBagSum": _schema(
        "BilinearBagSum",
        [("table", "T"), ("uv", "F"), ("view", "I"), ("weights", "W")],
        [("out", "T")],
        [("T", _FLOATS), ("F", _FLOATS), ("I", ["tensor(int64)"]), ("W", _FLOATS)],
        ["offset", "height", "width", "cams"],
    ),
    "NeighbourAttention": _schema(
        "NeighbourAttention",
        [("q", "T"), ("keys", "T"), ("vals", "T"), ("nbr_idx", "I"), ("nbr_valid", "B")],
        [("out", "T")],
        [("T", _FLOATS), ("I", ["tensor(int64)"]), ("B", ["tensor(bool)"])],
        ["heads"],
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


def _bilinear_bag_sum_translation(table, uv, view, weights, offset: int, height: int, width: int, cams: int):
    return _OPS["BilinearBagSum"](
        table, uv, view, weights, offset=offset, height=height, width=width, cams=cams
    )


def _neighbour_attention_translation(q, keys, vals, nbr_idx, nbr_valid, heads: int):
    return _OPS["NeighbourAttention"](q, keys, vals, nbr_idx, nbr_valid, heads=heads)


def translation_table() -> dict:
    """custom_translation_table for torch.onnx.export: torch.ops.sparc.* -> one sparc-domain node."""
    import torch

    import sparc.ops.custom  # noqa: F401  (registers torch.ops.sparc.*)

    return {
        torch.ops.sparc.knn.default: _knn_translation,
        torch.ops.sparc.column_topk.default: _column_topk_translation,
        torch.ops.sparc.topk_gather.default: _topk_gather_translation,
        torch.ops.sparc.grouped_bag_sum.default: _grouped_bag_sum_translation,
        torch.ops.sparc.bilinear_bag_sum.default: _bilinear_bag_sum_translation,
        torch.ops.sparc.neighbour_attention.default: _neighbour_attention_translation,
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
    if any(n.domain == DOMAIN for n in fn.node):  # a body that calls another sparc op
        fn.opset_import.add(domain=DOMAIN, version=DOMAIN_VERSION)
    return fn


def attach_functions(model: onnx.ModelProto) -> list[str]:
    """Adds the model-local function of every sparc op the graph uses; returns their names."""
    unknown = [n.op_type for n in model.graph.node if n.domain == DOMAIN and n.op_type not in FUNCTIONS]
    if unknown:
        raise ValueError(f"sparc-domain nodes without a decomposition: {sorted(set(unknown))}")
    opset = _default_opset(model)
    have = {(f.domain, f.name) for f in model.functions}
    names = used_ops(model)
    for name in [*names, *(c for n in names for c in COMPANIONS.get(n, ()))]:
        if (DOMAIN, name) not in have:
            model.functions.append(function_proto(name, opset))
            have.add((DOMAIN, name))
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


def domains(model: onnx.ModelProto) -> set[str]:
    """Domains of all nodes of the graph and its functions ('' = the standard ONNX domain)."""
    found = {n.domain for n in model.graph.node}
    for f in model.functions:
        found |= {n.domain for n in f.node} | {f.domain}
    return found
