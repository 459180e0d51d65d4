"""ONNX export of LiteMatch: one graph ``(left, right) -> (disparity, confidence)``, verified.

- The dynamo exporter (``torch.onnx.export(dynamo=True)``) at opset 18; H and W are dynamic as
  multiples of `PAD_MULTIPLE` (derived dims), the batch is static unless asked otherwise.
- The FFT high-pass is plain Range/Sin/MatMul ops (see `model.highpass`): the graph holds no DFT
  and no custom-domain op, which is checked after every export.
- The IR iteration count is fixed at export (the loop is unrolled).
- fp16 keeps float32 I/O and keeps the numerically delicate parts in float32 (`to_fp16`).
- Verification (on by default): ``onnx.checker`` with ``full_check``, then onnxruntime (CPU) against
  the torch model on rendered stereo pairs, at the export size and, for a dynamic graph, a second size.
  The file appears at `path` only once it passed.
"""
from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.config import MIN_SIDE, PAD_MULTIPLE, LiteMatchConfig
from ..core.extras import require
from ..core.onnx_meta import DEFAULT_OPSET, INPUT_NAMES, OUTPUT_NAMES, build_metadata, op_histogram, write_metadata
from ..io import atomic_path

torch = require("torch", "ONNX export")
onnx = require("onnx", "ONNX export")

#: Spectral ops that must never reach the graph (slow on CPU, missing on CUDA EP and TensorRT).
FORBIDDEN_OPS = frozenset({"DFT", "STFT"})
FP32_MAX_ABS_TOL = 1e-3       # px (disparity) and probability (confidence), float32 graph vs torch
FP16_MEAN_ABS_TOL = 0.05      # px, mean |disparity difference| of an fp16 graph vs torch float32
#: Trace and verification size of a dynamic graph unless one is given.
DEFAULT_EXAMPLE_SIZE = (8 * PAD_MULTIPLE, 16 * PAD_MULTIPLE)
#: Ops kept in float32 in an fp16 graph: LayerNorm (mean, pow, sqrt, div), softmax, the
#: L2 normalisation of the attention, matmuls (high-pass and attention) and sin.
FP16_BLOCKED_OPS = ("ReduceMean", "Pow", "Sqrt", "Div", "Softmax", "ReduceL2", "MatMul", "Sin")

_LOG = logging.getLogger(__name__)
Log = Callable[[str], None]


class ExportError(RuntimeError):
    """The exported graph is invalid, holds a forbidden op, or disagrees with the torch model."""


@dataclass(frozen=True)
class Parity:
    """onnxruntime vs torch on one rendered pair of `height` x `width`."""

    height: int
    width: int
    max_abs_disparity: float
    mean_abs_disparity: float
    max_abs_confidence: float

    def failure(self, precision: str) -> str | None:
        """Why this comparison fails the tolerance of `precision`, or None when it passes."""
        if precision == "fp16":
            if not self.mean_abs_disparity <= FP16_MEAN_ABS_TOL:      # `not <=` also catches NaN
                return f"mean |disparity diff| {self.mean_abs_disparity:.4g} px > {FP16_MEAN_ABS_TOL} px"
            return None
        for name, value in (("disparity", self.max_abs_disparity), ("confidence", self.max_abs_confidence)):
            if not value <= FP32_MAX_ABS_TOL:
                return f"max |{name} diff| {value:.4g} > {FP32_MAX_ABS_TOL}"
        return None

    def __str__(self) -> str:
        return (f"{self.height}x{self.width}: disparity max |diff| {self.max_abs_disparity:.3g} px, "
                f"mean |diff| {self.mean_abs_disparity:.3g} px; confidence max |diff| {self.max_abs_confidence:.3g}")


@dataclass(frozen=True)
class ExportReport:
    """What `export_onnx` wrote: `seconds` is the export itself, `verify_seconds` the checks (None if off).
    `reused` is the verified graph copied instead of exporting (`cache.copy_report`): the cached export,
    or the graph a manifest entry ships when `shipped` names that entry."""

    path: Path
    size_bytes: int
    seconds: float
    verify_seconds: float | None
    node_count: int
    op_histogram: dict[str, int]
    parity: tuple[Parity, ...]
    metadata: dict[str, Any]
    reused: Path | None = None
    shipped: str | None = None


class _InferGraph(torch.nn.Module):
    """The deployment form that is traced: forward(left, right) -> (disparity, confidence)."""

    def __init__(self, model: torch.nn.Module, iters: int | None):
        super().__init__()
        self.model = model
        self.iters = iters

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.model.infer(left, right, iters=self.iters)


# --------------------------------------------------------------------------- inputs

def fixture_pair(height: int, width: int, batch: int = 1, seed: int = 0, max_disp: float = 192.0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Rendered stereo pairs (`render_pair`, seeds seed..seed+batch-1) as float32 (batch,3,H,W) RGB 0..255."""
    from ..data.synthetic import render_pair

    samples = [render_pair(seed + i, height, width, max_disp) for i in range(batch)]

    def stack(images: list[np.ndarray]) -> np.ndarray:
        return np.ascontiguousarray(np.stack(images).transpose(0, 3, 1, 2), dtype=np.float32)

    return stack([s.left for s in samples]), stack([s.right for s in samples])


def check_size(height: int, width: int, dynamic: bool) -> None:
    """Raise ValueError unless an export size is valid: multiples of 32, and for tracing a dynamic graph
    at least two blocks per side (torch.export would fix a dimension traced at one; the graph still
    runs at one)."""
    lowest = 2 * PAD_MULTIPLE if dynamic else MIN_SIDE
    for name, value in (("height", height), ("width", width)):
        if value % PAD_MULTIPLE or value < lowest:
            purpose = " to trace a dynamic graph" if dynamic else ""
            raise ValueError(f"{name} must be a multiple of {PAD_MULTIPLE} and at least {lowest}{purpose}, "
                             f"got {value}")


def _export_config(cfg: LiteMatchConfig, iters: int | None) -> LiteMatchConfig:
    """The model's config with the IR iteration count the graph will have."""
    if iters is None:
        return cfg
    if cfg.variant != "ir":
        raise ValueError(f"iters={iters} applies only to the 'ir' variant; this model is {cfg.variant!r}")
    if iters < 1:
        raise ValueError(f"iters must be >= 1, got {iters}")
    return dataclasses.replace(cfg, ir_iters=int(iters))


def _dynamic_shapes(dynamic: bool, dynamic_batch: bool) -> dict[str, dict[int, Any]] | None:
    """dynamic_shapes for torch.export: H = 32*h32, W = 32*w32 and optionally the batch."""
    from torch.export import Dim

    axes: dict[int, Any] = {}
    if dynamic_batch:
        axes[0] = Dim("batch", min=1)
    if dynamic:
        blocks = -(-MIN_SIDE // PAD_MULTIPLE)
        axes[2] = PAD_MULTIPLE * Dim("h32", min=blocks)
        axes[3] = PAD_MULTIPLE * Dim("w32", min=blocks)
    return {name: axes for name in INPUT_NAMES} if axes else None


# --------------------------------------------------------------------------- graph checks and fp16

def _all_nodes(model: onnx.ModelProto) -> list[onnx.NodeProto]:
    return [*model.graph.node, *(n for f in model.functions for n in f.node)]


def assert_plain_ops(model: onnx.ModelProto) -> None:
    """Raise ExportError if the graph holds a DFT-like op or any op outside the default ONNX domain."""
    nodes = _all_nodes(model)
    forbidden = sorted({n.op_type for n in nodes} & FORBIDDEN_OPS)
    if forbidden:
        raise ExportError(f"the graph contains {forbidden}: the high-pass must be exported in its separable "
                          "matmul form (litematch_sdk.model.highpass), not through torch.fft")
    custom = sorted({f"{n.domain}::{n.op_type}" for n in nodes if n.domain not in ("", "ai.onnx")})
    if custom:
        raise ExportError(f"the graph contains custom-domain ops {custom}; only standard ONNX ops are allowed")


def _shape_only_nodes(graph: onnx.GraphProto) -> list[str]:
    """Nodes computed from shapes and constants only (e.g. the high-pass matrices A_H, A_W)."""
    data = {v.name for v in graph.input}
    names = []
    for node in graph.node:                          # ONNX graphs are topologically sorted
        if node.op_type == "Shape" or not any(i in data for i in node.input):
            names.append(node.name)
        else:
            data.update(node.output)
    return names


def _output_cone(graph: onnx.GraphProto) -> list[str]:
    """Nodes between the last convolutions and the outputs: cost volumes, soft-argmax, residual
    adds and convex upsampling, where fp16 rounding of large disparities would show."""
    producer = {o: n for n in graph.node for o in n.output}
    todo, seen = [v.name for v in graph.output], set()
    while todo:
        node = producer.get(todo.pop())
        if node is None or node.name in seen or node.op_type == "Conv":
            continue
        seen.add(node.name)
        todo.extend(node.input)
    return sorted(seen)


def _cast_to(node: onnx.NodeProto) -> int:
    return next(a.i for a in node.attribute if a.name == "to")


def _drop_cast_round_trips(graph: onnx.GraphProto) -> None:
    """Rewire Cast(->fp32)(Cast(->fp16)(x)) to Cast(->fp32)(x), so consecutive float32 nodes of an
    fp16 graph pass float32 between them instead of a value rounded to fp16, and drop dead casts."""
    producer = {o: n for n in graph.node for o in n.output}
    for node in graph.node:
        if node.op_type == "Cast" and _cast_to(node) == onnx.TensorProto.FLOAT:
            src = producer.get(node.input[0])
            if src is not None and src.op_type == "Cast" and _cast_to(src) == onnx.TensorProto.FLOAT16:
                node.input[0] = src.input[0]
    used = {i for n in graph.node for i in n.input} | {v.name for v in graph.output}
    _set_nodes(graph, [n for n in graph.node if n.op_type != "Cast" or n.output[0] in used])


def _set_nodes(graph: onnx.GraphProto, nodes: list[onnx.NodeProto]) -> None:
    """Replace the graph's nodes with `nodes` in topological order (the fp16 converter appends its
    casts at the end, which onnx.checker rejects)."""
    ready = {v.name for v in graph.input} | {t.name for t in graph.initializer} | {""}
    ordered, pending = [], list(nodes)
    while pending:
        waiting = []
        for node in pending:                   # one sweep places every node whose inputs exist
            if all(i in ready for i in node.input):
                ordered.append(node)
                ready.update(node.output)
            else:
                waiting.append(node)
        if len(waiting) == len(pending):
            raise ExportError(f"the fp16 graph has a cycle or a missing input at node {pending[0].name!r}")
        pending = waiting
    del graph.node[:]
    graph.node.extend(ordered)


def to_fp16(model: onnx.ModelProto) -> onnx.ModelProto:
    """An fp16 copy of a float32 graph with float32 inputs/outputs; `FP16_BLOCKED_OPS`, the shape-only
    nodes and the output cone stay float32."""
    from onnxruntime.transformers.float16 import DEFAULT_OP_BLOCK_LIST, convert_float_to_float16

    keep = _shape_only_nodes(model.graph) + _output_cone(model.graph)
    half = convert_float_to_float16(onnx.ModelProto.FromString(model.SerializeToString()), keep_io_types=True,
                                    op_block_list=[*DEFAULT_OP_BLOCK_LIST, *FP16_BLOCKED_OPS],
                                    node_block_list=keep)
    _drop_cast_round_trips(half.graph)
    del half.graph.value_info[:]          # the converter leaves stale float32 types in it; runtimes re-infer
    return half


# --------------------------------------------------------------------------- export

@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Silence the exporter's known, harmless chatter (torchvision ops, axis renaming, pytree notices)."""
    registration = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registration.level
    registration.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"# The axis name")
            warnings.filterwarnings("ignore", message=r".*LeafSpec", category=FutureWarning)
            yield
    finally:
        registration.setLevel(level)


def _trace(model: torch.nn.Module, iters: int | None, example: tuple[torch.Tensor, torch.Tensor], opset: int,
           dynamic_shapes: dict[str, Any] | None) -> onnx.ModelProto:
    left, right = example
    if torch.equal(left, right):         # the exporter then silently builds a wrong graph (pytorch#139646)
        raise ValueError("the example left and right images must differ")
    require("onnxscript", "ONNX export (torch.onnx's dynamo exporter)")
    with _quiet_exporter():
        program = torch.onnx.export(_InferGraph(model, iters).eval(), (left, right), dynamo=True,
                                    external_data=False, opset_version=opset, input_names=list(INPUT_NAMES),
                                    output_names=list(OUTPUT_NAMES), dynamic_shapes=dynamic_shapes,
                                    verbose=False)
    return program.model_proto


def _parity(session: Any, model: torch.nn.Module, iters: int | None, pair: tuple[np.ndarray, np.ndarray]
            ) -> Parity:
    left, right = pair
    device = next(model.parameters()).device
    with torch.no_grad():
        ref = model.infer(torch.from_numpy(left).to(device), torch.from_numpy(right).to(device), iters=iters)
    d_ref, c_ref = (t.cpu().numpy() for t in ref)
    d, c = session.run(list(OUTPUT_NAMES), dict(zip(INPUT_NAMES, pair, strict=True)))
    dd, dc = np.abs(d - d_ref), np.abs(c - c_ref)
    return Parity(left.shape[2], left.shape[3], float(dd.max()), float(dd.mean()), float(dc.max()))


def verify_graph(path: str | os.PathLike, model: torch.nn.Module, *, sizes: list[tuple[int, int]], batch: int,
                 precision: str, iters: int | None = None, log: Log | None = None) -> tuple[Parity, ...]:
    """Check the graph at `path` and compare it in onnxruntime (CPU) with `model` at each size;
    raise ExportError when it exceeds the tolerance of `precision`."""
    import onnxruntime as ort

    say = log or _LOG.info
    onnx.checker.check_model(os.fspath(path), full_check=True)
    session = ort.InferenceSession(os.fspath(path), providers=["CPUExecutionProvider"])
    results = []
    for i, (h, w) in enumerate(sizes):
        p = _parity(session, model, iters, fixture_pair(h, w, batch, seed=i, max_disp=model.cfg.max_disp))
        say(f"onnxruntime vs torch at {p}")
        results.append(p)
    failures = [f"{p.height}x{p.width}: {why}" for p in results if (why := p.failure(precision))]
    if failures:
        raise ExportError(f"the {precision} graph disagrees with the torch model: {'; '.join(failures)}. "
                          "An export that fails this is not written; please report it with the command you ran")
    return tuple(results)


def _checked_args(opset: int, dynamic: bool, height: int | None, width: int | None, batch: int,
                  dynamic_batch: bool) -> tuple[int, int]:
    """Validate the export options; returns the (height, width) to trace and verify at."""
    if opset < DEFAULT_OPSET:
        raise ValueError(f"opset must be >= {DEFAULT_OPSET} (the dynamo exporter's lowest), got {opset}")
    if not dynamic and (height is None or width is None):
        raise ValueError("a static export needs both height and width (multiples of 32)")
    if dynamic_batch and batch != 1:
        raise ValueError(f"batch={batch} fixes the batch size; it cannot be combined with dynamic_batch=True")
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    h, w = height or DEFAULT_EXAMPLE_SIZE[0], width or DEFAULT_EXAMPLE_SIZE[1]
    check_size(h, w, dynamic)
    return h, w


def _build(model: torch.nn.Module, cfg: LiteMatchConfig, size: tuple[int, int], batch: int, opset: int,
           dynamic: bool, dynamic_batch: bool, fp16: bool) -> onnx.ModelProto:
    """Trace the model into a checked (and optionally fp16) graph, without metadata."""
    device = next(model.parameters()).device
    example = tuple(torch.from_numpy(a).to(device) for a in fixture_pair(*size, batch, max_disp=cfg.max_disp))
    proto = _trace(model, cfg.ir_iters if cfg.variant == "ir" else None, example, opset,
                   _dynamic_shapes(dynamic, dynamic_batch))
    assert_plain_ops(proto)
    return to_fp16(proto) if fp16 else proto


def export_onnx(model: torch.nn.Module, path: str | os.PathLike, *, opset: int = DEFAULT_OPSET,
                dynamic: bool = True, height: int | None = None, width: int | None = None, batch: int = 1,
                dynamic_batch: bool = False, fp16: bool = False, verify: bool = True,
                weights_sha256: str | None = None, iters: int | None = None, random_init: bool | None = None,
                log: Log | None = None) -> ExportReport:
    """Export `model` (a LiteMatch) to a single-file ONNX graph at `path`.

    A dynamic graph takes any H, W that are multiples of 32 (`height`/`width` only set the trace
    and verification size, default `DEFAULT_EXAMPLE_SIZE`); a static one (``dynamic=False``) needs
    both. `iters` fixes the IR iteration count (default: the model's). `random_init` goes into the
    metadata; None means "random unless `weights_sha256` is given". Progress goes to `log`
    (default: this module's logger). Raises ValueError for bad arguments and ExportError when the
    graph fails a check; nothing is written at `path` then.
    """
    cfg = _export_config(model.cfg, iters)
    h, w = _checked_args(opset, dynamic, height, width, batch, dynamic_batch)
    example_batch = 2 if dynamic_batch else batch      # a traced batch of 1 would be specialised
    precision = "fp16" if fp16 else "fp32"
    say = log or _LOG.info
    metadata = build_metadata(
        cfg, weights_sha256=weights_sha256, opset=opset, precision=precision,
        random_init=weights_sha256 is None if random_init is None else random_init,
        height=None if dynamic else h, width=None if dynamic else w, batch=None if dynamic_batch else batch)
    was_training = model.training
    model.eval()
    try:
        start = time.perf_counter()
        proto = _build(model, cfg, (h, w), example_batch, opset, dynamic, dynamic_batch, fp16)
        write_metadata(proto, metadata)
        with atomic_path(path) as tmp:
            onnx.save(proto, tmp)
            seconds = time.perf_counter() - start
            say(f"exported {precision} graph: {len(proto.graph.node)} nodes in {seconds:.1f} s")
            parity, verify_seconds = (), None
            if verify:
                start = time.perf_counter()
                sizes = [(h, w), (h + PAD_MULTIPLE, w + PAD_MULTIPLE)] if dynamic else [(h, w)]
                parity = verify_graph(tmp, model, sizes=sizes, batch=example_batch, precision=precision,
                                      iters=metadata["iters"], log=say)
                verify_seconds = time.perf_counter() - start
    finally:
        model.train(was_training)
    out = Path(path)
    return ExportReport(path=out, size_bytes=out.stat().st_size, seconds=seconds, verify_seconds=verify_seconds,
                        node_count=len(proto.graph.node), op_histogram=op_histogram(proto), parity=parity,
                        metadata=metadata)
