"""The three custom-op kinds the model uses, as torch reference implementations.

- `knn`: k nearest valid keys per query (LSA, the radar encoder's neighbourhoods).
- `column_topk`: per image column the k projected points nearest to the column (SFF).
- `topk_gather`: top-k of a score vector and the table rows they index (memory push, decoding).
- `gather_rows`: Gather on flattened indices (never Expand + GatherElements); a plain helper.

All three select through `sparc.ops.topk.ordered_topk`: ties go to the lower index, as in ONNX TopK, so
the exported graphs pick the same entries as the reference when values tie exactly.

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

__all__ = ["knn", "column_topk", "topk_gather", "gather_rows"]
