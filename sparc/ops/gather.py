"""Row gather on flattened indices (exports as a single ONNX Gather on axis 0)."""

import torch


def gather_rows(table: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """table [R, *F], idx [*I] int64 in 0..R-1  ->  [*I, *F].

    `index_select` exports as Gather (plain indexing `table[idx]` exports as GatherND with [R, 1] indices).
    """
    flat = torch.index_select(table, 0, idx.reshape(-1))  # (prod(I), *F)
    return flat.reshape(*idx.shape, *table.shape[1:])  # (*I, *F)
