"""Graphs read back from the files the export wrote, on each access: between its passes the export
holds no graph in memory. For large, the FP32 graphs and radar buckets held as protos were ~420 MB of
the resident set through the FP16 and INT8 passes, whose ONNX Runtime sessions come on top; a read
costs ~0.3 s for its 179 MB camera graph, and the passes read each graph a few times."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path

import onnx


class SavedGraphs(Mapping[str, onnx.ModelProto]):
    """{graph: ModelProto} over written graph files; each lookup loads the file (callers keep what they
    read while they need it, and no longer)."""

    def __init__(self, paths: Mapping[str, Path]):
        self._paths = {g: Path(p) for g, p in paths.items()}

    def __getitem__(self, graph: str) -> onnx.ModelProto:
        return onnx.load(str(self._paths[graph]))

    def __iter__(self) -> Iterator[str]:
        return iter(self._paths)

    def __len__(self) -> int:
        return len(self._paths)
