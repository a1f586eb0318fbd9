"""Quantisation-aware fine-tuning: fake quantisation at the nodes, and in the scheme, of the export's QDQ pass.

The export's INT8 rung (sparc.export.int8) runs onnxruntime's quantize_static in QDQ format: per-channel
symmetric INT8 weights ([-127, 127], scale = max|w| / 127 per output channel) and per-tensor asymmetric
UINT8 activations on the input and the output of every quantised node. The export folds each camera
BatchNorm into its Conv before quantising (sparc.export.batchnorm), and this fine-tune emulates the fold:
a Conv followed by a BatchNorm has its output fake-quantised after that BatchNorm (the tensor the folded
Conv writes), and its weight fake-quantised unfolded, which is the folded weight's grid (a per-channel
scale k moves a symmetric per-channel INT8 grid with it: k * fq(W) = fq(k * W)). Where the quantiser
fuses the ReLU after such a Conv, the deployed tensor is the ReLU's output, quantised with the next Conv's
input scale (observed here after the ReLU too); the rounding before that ReLU is one the graph lacks.

Placement, by module type with the export's rule: every Conv2d of the camera backbone stage (the Conv
group; DESIGN's always-FP32 parts hold no camera Conv). `attach` makes each such Conv2d compute
`fq_out(conv(fq_in(x), fq_w(W)))`, or `fq_out(bn(conv(fq_in(x), fq_w(W))))` where a BatchNorm follows it
(`following_batchnorm`): the weight fake-quantised per output channel from its current values
(as the quantiser computes it from the final weights), the activations through moving-average min/max
observers that freeze after `QATSettings.freeze_observers_after` steps. The observers live outside the
model, so its state_dict (and every checkpoint) keeps the plain keys; `QuantSim.meta()` is what a QAT
checkpoint carries under meta["qat"]: per module (path inside the stage) its input and output
(scale, zero_point) and, for a folded one, the BatchNorm its output scale was observed after
("out_after"), which the export's hook (sparc.export.qat.qat_overrides) writes into the QDQ graph.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn
from torch.ao.quantization import FakeQuantize, MovingAverageMinMaxObserver

from sparc.train.errors import TrainError

META_KEY = "qat"  # the checkpoint meta entry holding QuantSim.meta()
META_VERSION = 2  # 2: output scales after a following BatchNorm (the fold emulated); 1: before it
WEIGHT_QMAX = 127  # symmetric INT8 weights in [-WEIGHT_QMAX, WEIGHT_QMAX] (onnxruntime's QInt8, symmetric)
ACT_QMIN, ACT_QMAX = 0, 255  # asymmetric UINT8 activations (onnxruntime's QUInt8, ActivationSymmetric off)
# The scheme recorded in the meta; the export's hook refuses scales learnt under another one.
SCHEME = {"weights": "QInt8 per-channel symmetric", "activations": "QUInt8 per-tensor asymmetric"}
STAGES = ("camera_backbone",)  # the graphs whose quantised nodes are emulated
_STAGE_ATTR = {"camera_backbone": "camera"}  # sparc.model.STAGE_ATTRS for the emulated stages


@dataclass
class QATSettings:
    stages: tuple[str, ...] = STAGES
    # EMA factor of the activation observers' min/max (torch's default 0.01 barely moves in 100 steps)
    observer_momentum: float = 0.05
    freeze_observers_after: int = 300  # steps; afterwards the scales are fixed and only weights learn
    exclude: tuple[str, ...] = field(default_factory=tuple)  # module paths (inside the stage) left FP32


def quantised_modules(model: nn.Module, graph: str, exclude: tuple[str, ...] = ()) -> dict[str, nn.Conv2d]:
    """{path inside the stage: Conv2d} fake-quantised for `graph`: every Conv2d of the stage not in
    `exclude`, the export's Conv group (its fixed-FP32 parts hold no camera Conv)."""
    if graph not in _STAGE_ATTR:
        raise TrainError(f"QAT stage {graph!r}: only {', '.join(_STAGE_ATTR)} is emulated so far")
    stage = getattr(model, _STAGE_ATTR[graph])
    return {name: m for name, m in stage.named_modules() if isinstance(m, nn.Conv2d) and name not in exclude}


def fake_quant_weight(w: torch.Tensor) -> torch.Tensor:
    """Per-output-channel symmetric INT8 fake quantisation of a Conv weight (C_out, C_in, kH, kW)."""
    amax = w.detach().abs().amax(dim=tuple(range(1, w.dim())))  # (C_out,)
    scale = (amax / WEIGHT_QMAX).clamp_min(torch.finfo(torch.float32).tiny).float()
    zero = torch.zeros_like(scale, dtype=torch.int32)
    return torch.fake_quantize_per_channel_affine(w, scale, zero, 0, -WEIGHT_QMAX, WEIGHT_QMAX)


def activation_fake_quant(momentum: float) -> FakeQuantize:
    """A per-tensor asymmetric UINT8 fake quantiser with a moving-average min/max observer."""
    return FakeQuantize(
        observer=MovingAverageMinMaxObserver,
        quant_min=ACT_QMIN,
        quant_max=ACT_QMAX,
        dtype=torch.quint8,
        qscheme=torch.per_tensor_affine,
        reduce_range=False,
        averaging_constant=momentum,
    )


def following_batchnorm(modules: dict[str, nn.Module], path: str) -> str | None:
    """The path of the BatchNorm2d a Conv's output goes straight into, by the module tree's torchvision
    naming (sparc.modules.resnet: `convK` -> `bnK`, a Sequential's `K` -> `K+1`, as in `downsample`);
    None when none follows (the FPN's Convs). These are the pairs the export's fold_batchnorm folds."""
    head, _, last = path.rpartition(".")
    prefix = f"{head}." if head else ""
    if last.startswith("conv"):
        candidate = f"{prefix}bn{last[len('conv') :]}"
    elif last.isdigit():
        candidate = f"{prefix}{int(last) + 1}"
    else:
        return None
    return candidate if isinstance(modules.get(candidate), nn.BatchNorm2d) else None


class QuantSim:
    """The fake quantisers attached to a model's quantised Conv2d modules (see the module docstring)."""

    def __init__(self, model: nn.Module, settings: QATSettings):
        self.settings = settings
        self.convs: dict[tuple[str, str], nn.Conv2d] = {}
        self.batchnorms: dict[tuple[str, str], tuple[str, nn.BatchNorm2d]] = {}  # per folded Conv
        self.quantisers = nn.ModuleDict()  # "<graph>:<path>:in|out" with dots as "/"; not in the model
        for graph in settings.stages:
            modules = dict(getattr(model, _STAGE_ATTR[graph]).named_modules())
            for path, conv in quantised_modules(model, graph, settings.exclude).items():
                self._attach_one(graph, path, conv, modules)

    def _attach_one(self, graph: str, path: str, conv: nn.Conv2d, modules: dict[str, nn.Module]) -> None:
        """Fake quantisers on one Conv (`modules`: its stage's, by path), its output's after its BN."""
        bn_path = following_batchnorm(modules, path)
        self.convs[(graph, path)] = conv
        fq_in, fq_out = (activation_fake_quant(self.settings.observer_momentum) for _ in range(2))
        self.quantisers[_key(graph, path, "in")] = fq_in
        self.quantisers[_key(graph, path, "out")] = fq_out
        if bn_path is None:
            conv.forward = _fake_quant_forward(conv, fq_in, fq_out)
            return
        bn = modules[bn_path]
        self.batchnorms[(graph, path)] = (bn_path, bn)
        conv.forward = _fake_quant_forward(conv, fq_in, None)
        bn.forward = _quantised_output(bn, fq_out)

    def detach(self) -> None:
        """The plain forwards back on every module (the model computes FP32 again)."""
        for module in [*self.convs.values(), *(bn for _, bn in self.batchnorms.values())]:
            module.__dict__.pop("forward", None)

    def on_step(self, step: int) -> None:
        """Freeze the observers once `step` (optimizer steps taken) reaches freeze_observers_after."""
        if step >= self.settings.freeze_observers_after:
            for fq in self.quantisers.values():
                fq.disable_observer()

    @property
    def observing(self) -> bool:
        return any(bool(fq.observer_enabled[0]) for fq in self.quantisers.values())

    def meta(self) -> dict:
        """The checkpoint's meta["qat"]: scheme and, per graph and module, input/output (scale, zp)."""
        graphs: dict[str, dict] = {}
        for graph, path in self.convs:
            entry = {side: _qparams(self.quantisers[_key(graph, path, side)]) for side in ("in", "out")}
            if (graph, path) in self.batchnorms:
                entry["out_after"] = self.batchnorms[(graph, path)][0]
            graphs.setdefault(graph, {})[path] = entry
        return {"version": META_VERSION, "scheme": dict(SCHEME), "graphs": graphs}


def _key(graph: str, path: str, side: str) -> str:
    return f"{graph}:{path.replace('.', '/')}:{side}"


def _qparams(fq: FakeQuantize) -> list:
    """[scale, zero_point] of a fake quantiser, as JSON numbers (the scale exactly its float32 value)."""
    return [float(fq.scale.reshape(-1)[0]), int(fq.zero_point.reshape(-1)[0])]


def _fake_quant_forward(conv: nn.Conv2d, fq_in: FakeQuantize, fq_out: FakeQuantize | None):
    """The Conv2d forward with its input, weight and (unless a BatchNorm follows) output fake-quantised."""

    def forward(x: torch.Tensor) -> torch.Tensor:
        y = conv._conv_forward(fq_in(x.float()), fake_quant_weight(conv.weight), conv.bias)
        return y if fq_out is None else fq_out(y.float())

    return forward


def _quantised_output(bn: nn.BatchNorm2d, fq_out: FakeQuantize):
    """The BatchNorm2d forward with its output fake-quantised: the folded Conv's output."""
    plain = type(bn).forward

    def forward(x: torch.Tensor) -> torch.Tensor:
        return fq_out(plain(bn, x).float())

    return forward


def attach(model: nn.Module, settings: QATSettings | None = None) -> QuantSim:
    """Fake quantisation on `model`'s quantised modules; observers start observing at the next forward."""
    sim = QuantSim(model, settings or QATSettings())
    if not sim.convs:
        raise TrainError(f"QAT: no Conv2d to fake-quantise in {settings.stages if settings else STAGES}")
    return sim
