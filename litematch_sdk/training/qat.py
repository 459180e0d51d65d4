"""int8 fake quantisation of LiteMatch's convolutions, for post-training calibration and
quantisation-aware fine-tuning, exported as a QDQ ONNX graph (docs/int8.md: tried, not shipped).

Every quantised ``nn.Conv2d`` becomes a `QConv2d`: its input is fake-quantised per tensor to
asymmetric uint8 (scale and zero point calibrated on procedural pairs, then fixed) and its weight
per output channel to symmetric int8 (scale = max |w| / 127, from the current weight). Everything
that is not a convolution stays float: the FFT high-pass (MatMuls), LayerNorm, the channel
attention (L2 norm, MatMul, Softmax), the correlation volume, the sub-bin arg-max read-out, the
residual adds and the convex upsampling. `SCOPES` name which convolutions are quantised.

torch's ``fake_quantize_per_tensor_affine`` / ``fake_quantize_per_channel_affine`` are what the
dynamo ONNX exporter writes as QuantizeLinear -> DequantizeLinear pairs, so the exported graph
is a standard QDQ graph that onnxruntime and OpenVINO run with int8 convolutions (opset 18, no
custom op). `freeze` fixes the weight scales as buffers before export.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable

from ..core.extras import require
from ..model.layers import QKVProjection

torch = require("torch", "int8 quantisation-aware training")
nn, F = torch.nn, torch.nn.functional

A_MIN, A_MAX = 0, 255            # activations: asymmetric uint8 per tensor
W_MIN, W_MAX = -128, 127         # weights: symmetric int8 per output channel (zero point 0), |q| <= 127

#: Which convolutions are quantised, by parameter-name prefix (None: all). "all" quantises every
#: convolution; "no-cost" keeps float the ones that read or write cost logits and disparities:
#: the cost-volume refinement (input: C0/C1, output: a residual added to the logits the arg-max
#: reads), E_corr's first convolution (input: C2), the disparity head (output: the D'2 residual)
#: and the upsampling mask's last convolution (output: softmax logits of the convex upsampling);
#: "encoders": only E1, E2 and the gated fusions, so from the cost volume on all is float.
SENSITIVE = ("cost_refine.", "refine.corr.motion.cost1", "refine.disp_head.", "refine.mask_head.conv2")
SCOPES = ("all", "no-cost", "encoders")
ENCODERS = ("e1.", "e2.", "fusions.")


def in_scope(name: str, scope: str) -> bool:
    """Whether the convolution with parameter prefix `name` is quantised in `scope`."""
    if scope == "all":
        return True
    if scope == "no-cost":
        return not name.startswith(SENSITIVE)
    if scope == "encoders":
        return name.startswith(ENCODERS)
    raise ValueError(f"unknown scope {scope!r}; choose one of {', '.join(SCOPES)}")


class ActQuant(nn.Module):
    """Per-tensor uint8 fake quantisation of an activation; `mode` "off", "observe" or "quant".

    "observe" records each batch's min and max; `calibrate` sets the range to their mean (the
    moving-average min/max of torch.ao's observers, less driven by one outlier batch than the
    global extremes), always including 0 so that zero padding is exact."""

    def __init__(self):
        super().__init__()
        self.register_buffer("scale", torch.ones(()))
        self.register_buffer("zero_point", torch.zeros((), dtype=torch.int32))
        self.mode = "off"
        self.seen: list[tuple[float, float]] = []
        self._qp: tuple[float, int] | None = None     # (scale, zero point) as Python numbers: what export takes

    def _load_from_state_dict(self, *args, **kwargs):
        self._qp = None
        super()._load_from_state_dict(*args, **kwargs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.mode == "observe":
            self.seen.append((float(x.detach().min()), float(x.detach().max())))
            return x
        if self.mode == "quant":
            if self._qp is None:
                self._qp = (float(self.scale), int(self.zero_point))
            return torch.fake_quantize_per_tensor_affine(x, *self._qp, A_MIN, A_MAX)
        if self.mode == "export":              # the same numbers, as the ops torch.export and ONNX know
            qd = torch.ops.quantized_decomposed
            q = qd.quantize_per_tensor(x, *self._qp, A_MIN, A_MAX, torch.uint8)
            return qd.dequantize_per_tensor(q, *self._qp, A_MIN, A_MAX, torch.uint8)
        return x

    def calibrate(self) -> None:
        if not self.seen:
            raise RuntimeError("calibrate() before any observed batch")
        lo = min(0.0, sum(s[0] for s in self.seen) / len(self.seen))
        hi = max(0.0, sum(s[1] for s in self.seen) / len(self.seen))
        scale = max(hi - lo, 1e-8) / (A_MAX - A_MIN)
        self.scale.fill_(scale)
        self.zero_point.fill_(int(min(A_MAX, max(A_MIN, round(-lo / scale)))))
        self.seen, self._qp = [], None


def weight_scale(w: torch.Tensor) -> torch.Tensor:
    """Per-output-channel symmetric int8 scale of a conv weight (Cout, ...)."""
    return (w.detach().abs().amax(dim=tuple(range(1, w.dim()))) / W_MAX).clamp_min(1e-12)


def quant_weight(w: torch.Tensor, scale: torch.Tensor, mode: str = "quant") -> torch.Tensor:
    """`w` fake-quantised per output channel; in mode "export" as quantize/dequantize ops."""
    if mode == "export":
        qd, zero = torch.ops.quantized_decomposed, torch.zeros(scale.shape, dtype=torch.int64)
        q = qd.quantize_per_channel(w, scale, zero, 0, W_MIN, W_MAX, torch.int8)
        return qd.dequantize_per_channel(q, scale, zero, 0, W_MIN, W_MAX, torch.int8)
    zero = torch.zeros(scale.shape, dtype=torch.int32, device=w.device)
    return torch.fake_quantize_per_channel_affine(w, scale, zero, 0, W_MIN, W_MAX)


def conv_weight(conv: nn.Conv2d, rows: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
    """The weight `conv` computes with (fake-quantised when it is a quantising `QConv2d`), or the
    rows `rows` picks of it."""
    pick = rows or (lambda t: t)
    if not isinstance(conv, QConv2d) or conv.act.mode not in ("quant", "export"):
        return pick(conv.weight)
    scale = conv.w_scale if conv.w_scale is not None else weight_scale(conv.weight)
    return quant_weight(pick(conv.weight), pick(scale), conv.act.mode)


class QConv2d(nn.Conv2d):
    """A Conv2d with fake-quantised input (`act`) and weight; off (float) until `set_mode`."""

    def setup(self) -> None:
        self.act = ActQuant()
        self.register_buffer("w_scale", None)       # set by `freeze` (export); else from the weight

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._conv_forward(self.act(x), conv_weight(self), self.bias)


class QuantQKVProjection(QKVProjection):
    """`QKVProjection` whose `select` (functional convs on rows of the fused weights) quantises too."""

    def select(self, x: torch.Tensor, parts: str) -> tuple[torch.Tensor, ...]:
        c = self.pw.out_channels // 3
        picks = [slice(i * c, (i + 1) * c) for i in ("qkv".index(p) for p in parts)]

        def rows(t: torch.Tensor) -> torch.Tensor:
            return torch.cat([t[s] for s in picks])

        def act(conv: nn.Conv2d, t: torch.Tensor) -> torch.Tensor:
            return conv.act(t) if isinstance(conv, QConv2d) else t

        y = F.conv2d(act(self.pw, self.norm(x)), conv_weight(self.pw, rows), rows(self.pw.bias))
        y = F.conv2d(act(self.dw, y), conv_weight(self.dw, rows), rows(self.dw.bias), padding=1, groups=len(parts) * c)
        return y.chunk(len(parts), dim=1)


def prepare(model: nn.Module, scope: str) -> list[str]:
    """Turn the in-scope convolutions of `model` into `QConv2d` in place (float until `set_mode`);
    returns their names."""
    names = []
    for name, module in model.named_modules():
        if type(module) is nn.Conv2d and in_scope(name, scope):
            module.__class__ = QConv2d
            module.setup()
            names.append(name)
        elif type(module) is QKVProjection:
            module.__class__ = QuantQKVProjection
    return names


def qconvs(model: nn.Module) -> Iterable[QConv2d]:
    return (m for m in model.modules() if isinstance(m, QConv2d))


def set_mode(model: nn.Module, mode: str) -> None:
    """"off" (float), "observe" (record activation ranges) or "quant" (fake int8)."""
    for m in qconvs(model):
        m.act.mode = mode


def calibrate(model: nn.Module, pairs: Iterable[tuple[torch.Tensor, torch.Tensor]]) -> None:
    """Observe the activation ranges on `pairs` (left, right tensors) and switch to "quant"."""
    set_mode(model, "observe")
    with torch.no_grad():
        for left, right in pairs:
            model.infer(left, right)
    for m in qconvs(model):
        m.act.calibrate()
    set_mode(model, "quant")


def freeze(model: nn.Module) -> None:
    """Fix every weight scale from the current weights and the activation parameters as Python
    numbers, and switch to mode "export" (quantize/dequantize ops that torch.export traces: the
    fake-quantize ops have no fake-tensor kernel), which computes what "quant" does."""
    import torch.ao.quantization.fx._decomposed  # noqa: F401 (registers torch.ops.quantized_decomposed)

    for m in qconvs(model):
        m.w_scale = weight_scale(m.weight)
        m.act._qp = (float(m.act.scale), int(m.act.zero_point))
        m.act.mode = "export"
