"""Row gather on flattened indices (exports as a single ONNX Gather)."""

import torch


def gather_rows(table: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """table [R, *F], idx [*I] int64 in 0..R-1  ->  [*I, *F]."""
    flat = table[idx.reshape(-1)]  # (prod(I), *F)
    return flat.reshape(*idx.shape, *table.shape[1:])  # (*I, *F)
