"""The custom ops the model uses, as torch reference implementations.

- `knn`: k nearest valid keys per query (LSA, the radar encoder's neighbourhoods).
- `column_topk`: per image column the k projected points nearest to the column (SFF).
- `topk_gather`: top-k of a score vector and the table rows they index (memory push, decoding).
- `grouped_bag_sum`: per-group weighted sums of gathered rows.
- `bilinear_bag_sum`: per-group weighted sums of bilinear samples of one feature level (perspective
  aggregation's sampling; its reference is corner rows into `grouped_bag_sum`).
- `neighbour_attention`: multi-head attention of each query over its k neighbours' rows of a key and a
  value table (the decoder's local self-attention).
- `gather_rows`: Gather on flattened indices (never Expand + GatherElements); a plain helper.

The three selections (knn, column_topk, topk_gather) go through `sparc.ops.topk.ordered_topk`: ties go to
the lower index, as in ONNX TopK, so the exported graphs pick the same entries as the reference when values
tie exactly.

The model calls these functions only through this module, so the exporter can route them to the
`sparc` ONNX domain or to their standard decomposition (see sparc.export). The reference code is the
semantics every other implementation is tested against.
"""

from sparc.ops.custom import dispatching
from sparc.ops.gather import gather_rows

# Each op runs its reference code, or torch.ops.sparc.* inside sparc.ops.custom.custom_ops_enabled().
knn = dispatching("knn")
column_topk = dispatching("column_topk")
topk_gather = dispatching("topk_gather")
grouped_bag_sum = dispatching("grouped_bag_sum")
bilinear_bag_sum = dispatching("bilinear_bag_sum")
neighbour_attention = dispatching("neighbour_attention")

__all__ = [
    "knn",
    "column_topk",
    "topk_gather",
    "grouped_bag_sum",
    "bilinear_bag_sum",
    "neighbour_attention",
    "gather_rows",
]
