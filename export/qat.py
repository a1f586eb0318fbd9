"""The INT8 rung's hook for QAT checkpoints: their learned activation scales as quantize_static overrides.

A QAT checkpoint (sparc-train --qat, sparc.train.qat) carries meta["qat"]: per graph, per quantised
module (its path inside the stage module), the (scale, zero_point) of its input and output. A graph's
Conv node is that module's when its weight initialiser is `<path>.weight` (the exporter names
initialisers after the stage's parameters). `qat_overrides` turns the meta into onnxruntime's
`TensorQuantOverrides` for the node's input and output tensors; the weights' per-channel scales the
quantiser computes from the weights themselves, as the fake quantisation did.

The INT8 pass folds each BatchNorm into its Conv first (sparc.export.batchnorm) and maps the scales
onto the folded graph. The folded weight is the original scaled per output channel, so its per-channel
symmetric INT8 grid is the one QAT trained on; the folded Conv writes the post-BN tensor, whose scale a
version-2 checkpoint learnt (its module's "out_after" names the BatchNorm). A version-1 checkpoint
learnt the pre-BN output's: those output scales, and any whose Conv was folded in one and not the
other, are left to calibration.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import onnx

from sparc.export.errors import ExportError

META_KEY = "qat"  # sparc.train.qat.META_KEY (the export does not import the training package)
META_VERSIONS = (1, 2)  # sparc.train.qat.META_VERSION: 2 observed folded Convs' outputs after the BN
# sparc.train.qat.SCHEME: the scheme the scales were learnt under, the one quantize_graph runs
SCHEME = {"weights": "QInt8 per-channel symmetric", "activations": "QUInt8 per-tensor asymmetric"}


def read_qat_meta(checkpoint) -> dict | None:
    """meta["qat"] of a checkpoint file (None for a checkpoint that was not QAT fine-tuned)."""
    from sparc.checkpoint import read_checkpoint

    _, _, meta = read_checkpoint(checkpoint)
    qat = meta.get(META_KEY)
    if qat is not None and (qat.get("version") not in META_VERSIONS or qat.get("scheme") != SCHEME):
        raise ExportError(
            f"{checkpoint}: its QAT scales (version {qat.get('version')}, scheme {qat.get('scheme')}) are "
            f"not this export's (versions {META_VERSIONS}, {SCHEME}); fine-tune again with this sparc-train --qat"
        )
    return qat


def conv_modules(model: onnx.ModelProto) -> dict[str, onnx.NodeProto]:
    """{module path inside the stage: Conv node} of a graph's Conv nodes with a named weight."""
    inits = {i.name for i in model.graph.initializer}
    return {
        n.input[1].removesuffix(".weight"): n
        for n in model.graph.node
        if n.op_type == "Conv" and len(n.input) > 1 and n.input[1] in inits and n.input[1].endswith(".weight")
    }


def qat_overrides(
    qat: dict | None,
    model: onnx.ModelProto,
    graph: str,
    folded_convs: frozenset[str] | set[str] = frozenset(),
    log: Callable[[str], None] = print,
) -> dict[str, list[dict]]:
    """{tensor: [{"scale", "zero_point"}]} for quantize_static's TensorQuantOverrides: the QAT scales of
    `graph`'s quantised Conv inputs and outputs in `model` (standard-op form, as quantised:
    `folded_convs` the Conv nodes a BatchNorm was folded into); {} without QAT meta. An output scale
    is used where it was learnt on the tensor the node writes (module docstring)."""
    modules = (qat or {}).get("graphs", {}).get(graph, {})
    if not modules:
        return {}
    nodes = conv_modules(model)
    missing = sorted(set(modules) - set(nodes))
    if missing:
        raise ExportError(
            f"{graph}: the checkpoint's QAT scales name modules with no Conv in the graph ({missing[:4]}"
            f"{' ...' if len(missing) > 4 else ''}); fine-tune again with this version's sparc-train --qat"
        )
    out: dict[str, list[dict]] = {}
    left = 0
    for path, sides in modules.items():
        node = nodes[path]
        pairs = [(node.input[0], sides["in"])]
        if bool(sides.get("out_after")) == (node.name in folded_convs):
            pairs.append((node.output[0], sides["out"]))
        else:
            left += 1
        for tensor, (scale, zero_point) in pairs:
            # a tensor read by two Convs had two observers of the same values: the first one's scale
            out.setdefault(
                tensor, [{"scale": np.array(scale, np.float32), "zero_point": np.array(zero_point, np.uint8)}]
            )
    if left:
        log(
            f"    int8 {graph}: {left} QAT output scales learnt on another tensor than the Conv writes, calibrated"
        )
    return out
