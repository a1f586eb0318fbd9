"""The sparc ops as torch custom ops, and the switch that routes `sparc.ops.*` to them.

By default `sparc.ops.knn` / `column_topk` / `topk_gather` / `grouped_bag_sum` / `bilinear_bag_sum` /
`neighbour_attention` run their torch reference code. Inside
`custom_ops_enabled()` they call `torch.ops.sparc.*` instead: opaque ops (with fake kernels for
tracing) that `torch.export` keeps as single nodes, so the ONNX exporter can translate each into one
node of the ONNX domain `sparc` (sparc.export.ops). Eager results are identical in both modes: the
custom ops' CPU kernels are the reference functions.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import threading
from collections.abc import Callable, Iterator

import torch

from sparc.ops.bag_sum import grouped_bag_sum as _grouped_bag_sum_ref
from sparc.ops.bilinear_bag_sum import bilinear_bag_sum as _bilinear_bag_sum_ref
from sparc.ops.column_topk import column_topk as _column_topk_ref
from sparc.ops.knn import knn as _knn_ref
from sparc.ops.neighbour_attention import neighbour_attention as _neighbour_attention_ref
from sparc.ops.topk_gather import topk_gather as _topk_gather_ref

_STATE = threading.local()


def current_mode() -> str:
    """ "custom" inside `custom_ops_enabled()`, else "reference"."""
    return getattr(_STATE, "mode", "reference")


@contextlib.contextmanager
def custom_ops_enabled(enabled: bool = True) -> Iterator[None]:
    """Routes sparc.ops.knn / column_topk / topk_gather / grouped_bag_sum / bilinear_bag_sum /
    neighbour_attention to torch.ops.sparc.*."""
    previous = current_mode()
    _STATE.mode = "custom" if enabled else "reference"
    try:
        yield
    finally:
        _STATE.mode = previous


# --- torch.library registrations ---------------------------------------------------------------
@torch.library.custom_op("sparc::knn", mutates_args=())
def knn_op(
    query: torch.Tensor, keys: torch.Tensor, key_valid: torch.Tensor, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    idx, valid = _knn_ref(query, keys, key_valid, k)
    return idx.clone(), valid.clone()


@knn_op.register_fake
def _knn_fake(query, keys, key_valid, k):
    q = query.shape[0]
    return query.new_empty((q, k), dtype=torch.int64), query.new_empty((q, k), dtype=torch.bool)


@torch.library.custom_op("sparc::column_topk", mutates_args=())
def column_topk_op(
    u: torch.Tensor, valid: torch.Tensor, centers: torch.Tensor, k: int
) -> tuple[torch.Tensor, torch.Tensor]:
    idx, sel_valid = _column_topk_ref(u, valid, centers, k)
    return idx.clone(), sel_valid.clone()


@column_topk_op.register_fake
def _column_topk_fake(u, valid, centers, k):
    shape = (u.shape[0], centers.shape[0], k)  # (N, W, k)
    return u.new_empty(shape, dtype=torch.int64), u.new_empty(shape, dtype=torch.bool)


@torch.library.custom_op("sparc::topk_gather", mutates_args=())
def topk_gather_op(
    scores: torch.Tensor, table: torch.Tensor, k: int, row_divisor: int = 1
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    top, idx, rows = _topk_gather_ref(scores, table, k, row_divisor)
    return top.clone(), idx.clone(), rows.clone()


@topk_gather_op.register_fake
def _topk_gather_fake(scores, table, k, row_divisor=1):
    return (
        scores.new_empty((k,)),
        scores.new_empty((k,), dtype=torch.int64),
        table.new_empty((k, *table.shape[1:])),
    )


@torch.library.custom_op("sparc::grouped_bag_sum", mutates_args=())
def grouped_bag_sum_op(table: torch.Tensor, idx: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    return _grouped_bag_sum_ref(table, idx, weights).clone()


@grouped_bag_sum_op.register_fake
def _grouped_bag_sum_fake(table, idx, weights):
    return table.new_empty((idx.shape[0], table.shape[1]))


@torch.library.custom_op("sparc::bilinear_bag_sum", mutates_args=())
def bilinear_bag_sum_op(
    table: torch.Tensor,
    uv: torch.Tensor,
    view: torch.Tensor,
    weights: torch.Tensor,
    offset: int,
    height: int,
    width: int,
    cams: int,
) -> torch.Tensor:
    return _bilinear_bag_sum_ref(table, uv, view, weights, offset, height, width, cams).clone()


@bilinear_bag_sum_op.register_fake
def _bilinear_bag_sum_fake(table, uv, view, weights, offset, height, width, cams):
    return table.new_empty((weights.shape[0], table.shape[1]))


@torch.library.custom_op("sparc::neighbour_attention", mutates_args=())
def neighbour_attention_op(
    q: torch.Tensor,
    keys: torch.Tensor,
    vals: torch.Tensor,
    nbr_idx: torch.Tensor,
    nbr_valid: torch.Tensor,
    heads: int,
) -> torch.Tensor:
    return _neighbour_attention_ref(q, keys, vals, nbr_idx, nbr_valid, heads).clone()


@neighbour_attention_op.register_fake
def _neighbour_attention_fake(q, keys, vals, nbr_idx, nbr_valid, heads):
    return vals.new_empty((q.shape[0], vals.shape[1]))


_CUSTOM = {
    "knn": knn_op,
    "column_topk": column_topk_op,
    "topk_gather": topk_gather_op,
    "grouped_bag_sum": grouped_bag_sum_op,
    "bilinear_bag_sum": bilinear_bag_sum_op,
    "neighbour_attention": neighbour_attention_op,
}
REFERENCES = {
    "knn": _knn_ref,
    "column_topk": _column_topk_ref,
    "topk_gather": _topk_gather_ref,
    "grouped_bag_sum": _grouped_bag_sum_ref,
    "bilinear_bag_sum": _bilinear_bag_sum_ref,
    "neighbour_attention": _neighbour_attention_ref,
}


def dispatching(name: str) -> Callable:
    """The public `sparc.ops.<name>`: the reference function's signature and semantics, routed to
    the torch custom op while `custom_ops_enabled()` is active."""
    reference = REFERENCES[name]
    signature = inspect.signature(reference)
    custom = _CUSTOM[name]

    @functools.wraps(reference)
    def op(*args, **kwargs):
        if current_mode() != "custom":
            return reference(*args, **kwargs)
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        return custom(*bound.args)

    return op
