"""Removing what no node reads any more after a graph edit (BatchNorm folding, INT8 fix-ups)."""

from __future__ import annotations

import onnx


def prune(model: onnx.ModelProto, dead_ops: tuple[str, ...] = ()) -> None:
    """In place: removes the nodes of `dead_ops` types (in that order, so a QuantizeLinear that fed only
    a removed DequantizeLinear goes too) whose outputs neither a node nor the graph output reads, then
    the initialisers nothing reads and the value infos nothing writes."""
    for op in dead_ops:
        read = _read(model)
        keep = [n for n in model.graph.node if n.op_type != op or any(o in read for o in n.output)]
        del model.graph.node[:]
        model.graph.node.extend(keep)
    read = _read(model)
    live = [i for i in model.graph.initializer if i.name in read]
    del model.graph.initializer[:]
    model.graph.initializer.extend(live)
    written = {o for n in model.graph.node for o in n.output} | {i.name for i in model.graph.input}
    infos = [v for v in model.graph.value_info if v.name in written]
    del model.graph.value_info[:]
    model.graph.value_info.extend(infos)


def _read(model: onnx.ModelProto) -> set[str]:
    """Every tensor name a node or the graph output reads."""
    return {i for n in model.graph.node for i in n.input} | {o.name for o in model.graph.output}
