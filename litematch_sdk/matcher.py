"""`StereoMatcher`: one ``predict()`` over the PyTorch, onnxruntime and OpenVINO backends.

    from litematch_sdk import StereoMatcher
    matcher = StereoMatcher("base")                       # manifest name, .pt checkpoint or .onnx graph
    result = matcher.predict("left.png", "right.png")
    result.save("disparity.png")                          # coloured; .pfm / .npy write the raw values

Backend "auto" (`auto_backend`) runs, on CPU, OpenVINO if installed, else onnxruntime, else
torch; on CUDA, onnxruntime with its CUDA/TensorRT providers, else torch. The graph is the
``.onnx`` given, or the one exported once from trained weights into ``<home>/onnx/<key>.onnx``
(``<home>`` as in `litematch_sdk.cache.home_dir`: ``$LITEMATCH_HOME``, else
``~/.cache/litematch``), used only after it proves it belongs to the checkpoint. Random-init
weights (never cached) run on torch. A manifest name whose entry lists an exported graph
(`litematch_sdk.weights.graph`, shipped for the released checkpoints) runs that graph, checked
against the entry, with no export step and without torch: what a light install runs.

Input rules: left and right must have the same size, and each side must be at least the
model's minimum side (`litematch_sdk.config.MIN_SIDE`, 32 px) both before and after the
optional ``scale`` / ``max_side`` resize. The pair is padded on the right and bottom (edge
replication) to the model's pad multiple and the outputs are cropped back exactly.
"""
from __future__ import annotations

import logging
import os
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .backends import PRECISIONS, Backend, BackendError, registry
from .backends.registry import GraphRequest, auto_backend  # noqa: F401  (auto_backend: public here)
from .cache import onnx_cache_dir, onnx_cache_key  # noqa: F401  (public here since the first release)
from .caller import warn
from .disparity_range import DisparityRangeWarning, check_range, disparity_limit
from .extras import require
from .io import load_image, save_image, write_disparity
from .memory import MemoryLimitError, check_memory
from .output_checks import screen_outputs
from .pointcloud import PointCloud, disparity_to_depth, disparity_to_points
from .preprocess import Plan, from_network, make_plan, to_network
from .stereo_input import load_pair, peek_size
from .validity import ValidityOptions
from .viz import ColorRange, DepthScale, Style, apply_range, color_range, depth_ticks, panel, png_text, with_colorbar

if TYPE_CHECKING:
    from .camera import Rectification, StereoRig

PathLike = str | os.PathLike
ImageSource = Any            # a path, a numpy array or a PIL image: see litematch_sdk.io.load_image
#: What ``backend=`` accepts, from the backend table (`litematch_sdk.backends.registry`).
BACKENDS = registry.choices()
SAVE_KINDS = ("color", "raw", "confidence")
RAW_SUFFIXES = (".pfm", ".npy")
#: The `predict` options a batched `predict_batch` honours (with their defaults); any other runs pairs one by one.
BATCHABLE_OPTIONS = {"scale": None, "max_side": None, "bgr": False, "value_range": None}
_LOG = logging.getLogger(__name__)
#: The confidence colouring of `StereoResult.panel`.
CONFIDENCE_RANGE = ColorRange(0.0, 1.0, "viridis", "", "confidence")
UNTRAINED_WARNING = ("LiteMatch is running with UNTRAINED random weights: its disparity maps are meaningless. "
                     "Load a trained checkpoint (see `litematch weights list`) for real results.")


# --------------------------------------------------------------------------- result

@dataclass(frozen=True, eq=False)            # arrays: compare fields with numpy, not ==
class StereoResult:
    """One prediction at the input resolution.

    `disparity` is float32 HxW in positive input pixels (x_right = x_left - d), `confidence`
    float32 HxW in [0, 1], `valid` where the disparity is finite and > 0 and passed the
    filters asked for (`litematch_sdk.validity`), and `metadata` records the backend, model,
    sizes and the latency split. `image` is the uint8 RGB left view the disparity refers to
    (the rectified one with a rig) and `rectification` the rectified geometry, when known.
    """

    disparity: np.ndarray
    confidence: np.ndarray
    valid: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)
    image: np.ndarray | None = None
    rectification: "Rectification | None" = None

    def colorize(self, cmap: str = "turbo", vmin: float | None = None, vmax: float | None = None, *,
                 colorbar: bool = False, fx: float | None = None, baseline: float | None = None) -> np.ndarray:
        """The disparity as uint8 HxWx3 RGB; invalid pixels are black (see `litematch_sdk.viz.colorize`).

        The range used (`vmin`/`vmax`, robust percentiles where None, and `cmap`) is recorded in
        ``metadata["color_range"]``. `colorbar` adds a labelled bar on the right: in pixels of
        disparity, or in metres of depth when `fx` (px) and `baseline` (m) are given or the result
        was predicted with a rig (its focal length, baseline, unit and doffs: `viz.DepthScale`).
        """
        return self._colorized(cmap, vmin, vmax, colorbar, self.depth_scale(fx, baseline) if colorbar else None)

    def _colorized(self, cmap: str, vmin: float | None, vmax: float | None, colorbar: bool,
                   scale: DepthScale | None) -> np.ndarray:
        """`colorize` with the bar's labels decided: metres of `scale`, or pixels when None."""
        rng = color_range(self.disparity, self.valid, vmin=vmin, vmax=vmax, cmap=cmap)
        self.metadata["color_range"] = rng.as_dict()
        img = apply_range(self.disparity, rng, self.valid)
        if not colorbar:
            return img
        if scale is None:
            return with_colorbar(img, rng)
        return with_colorbar(img, rng, depth_ticks(rng, scale), title="m")

    def depth_scale(self, fx: float | None = None, baseline: float | None = None) -> DepthScale | None:
        """How the pictures label metres: `fx` (px) with `baseline` (m) when given, else the rig's
        rectified geometry after ``predict(..., rig=)``, else None (pixels)."""
        if fx is not None or baseline is not None:
            if fx is None or baseline is None:
                raise ValueError("a colour bar or depth tile in metres needs both fx (focal length, px) "
                                 "and baseline (m)")
            return DepthScale(fx, baseline)
        return None if self.rectification is None else DepthScale.of(self.rectification)

    def panel(self, left: ImageSource | None = None, cmap: str = "turbo", vmin: float | None = None,
              vmax: float | None = None, *, fx: float | None = None, baseline: float | None = None,
              min_depth: float | None = None, max_depth: float | None = None) -> np.ndarray:
        """A report figure (uint8 RGB): the left image (`left`, else the result's `image`), the
        disparity with its bar (px, always), the confidence with its bar, and with metres (`fx`
        and `baseline`, or a rig: see `depth_scale`) the depth with its bar (m, near in the warm
        colours; depths outside [`min_depth`, `max_depth`], in the rig's unit, are left out as
        `to_depth` leaves them out); the ranges go into ``metadata["color_range"]`` / ``["depth_color_range"]``."""
        if left is None and self.image is None:
            raise ValueError("the panel shows the left image: pass left= (this result carries no image)")
        left_rgb = load_image(self.image if left is None else left)
        if left_rgb.shape[:2] != self.disparity.shape:
            raise ValueError(f"the left image is {left_rgb.shape[1]}x{left_rgb.shape[0]} (WxH) but the disparity "
                             f"{self.disparity.shape[1]}x{self.disparity.shape[0]}; pass this prediction's left image")
        scale = self.depth_scale(fx, baseline)
        tiles = [("left", left_rgb), ("disparity (px)", self._colorized(cmap, vmin, vmax, True, None)),
                 ("confidence", with_colorbar(apply_range(self.confidence, CONFIDENCE_RANGE), CONFIDENCE_RANGE))]
        if scale is not None:
            depth = scale.metres(self.disparity, self.valid, min_depth=min_depth, max_depth=max_depth)
            near_far = color_range(depth, cmap=cmap)
            rng = ColorRange(near_far.vmax, near_far.vmin, cmap, "m", "depth")       # near gets the warm end
            self.metadata["depth_color_range"] = rng.as_dict()
            tiles.append(("depth (m)", with_colorbar(apply_range(depth, rng), rng)))
        return panel(tiles, columns=2 if len(tiles) == 4 else 3)

    def render(self, style: Style, left: ImageSource | None = None,
               depth_range: tuple[float | None, float | None] = (None, None)) -> np.ndarray:
        """The picture `style` asks for: the panel (of `left`, else the result's `image`; its depth
        tile keeps the depths in `depth_range`) or the coloured disparity."""
        if style.panel:
            return self.panel(left, style.cmap, style.vmin, style.vmax, fx=style.fx, baseline=style.baseline,
                              min_depth=depth_range[0], max_depth=depth_range[1])
        return self.colorize(style.cmap, style.vmin, style.vmax, colorbar=style.colorbar, fx=style.fx,
                             baseline=style.baseline)

    def _geometry(self, rig: "StereoRig | None") -> "Rectification":
        if rig is not None:
            h, w = self.disparity.shape
            return rig.rectification((w, h))
        if self.rectification is None:
            raise ValueError("this result has no camera geometry: pass rig=StereoRig.from_file(...) (or fx and "
                             "baseline to to_depth), or predict with rig=")
        return self.rectification

    def to_depth(self, fx: float | None = None, baseline: float | None = None, *, doffs: float = 0.0,
                 rig: "StereoRig | None" = None, min_depth: float | None = None,
                 max_depth: float | None = None) -> np.ndarray:
        """Depth = f * B / (disparity + doffs) as float32 HxW, NaN where invalid or outside the range.

        Give `fx` (rectified focal length, input pixels), `baseline` and `doffs` (cx_right -
        cx_left, pixels), or a `rig`, or nothing after ``predict(..., rig=)``; the depth is in
        the baseline's unit (the rig's `unit`). See `litematch_sdk.pointcloud.disparity_to_depth`.
        """
        if fx is None and baseline is None:
            g = self._geometry(rig)
            fx, baseline, doffs = g.focal, g.baseline, g.doffs
        elif fx is None or baseline is None or rig is not None:
            raise ValueError("give fx and baseline together, or a rig, not both")
        return disparity_to_depth(self.disparity, fx, baseline, doffs, valid=self.valid,
                                  min_depth=min_depth, max_depth=max_depth)

    def to_points(self, rig: "StereoRig | None" = None, *, min_depth: float | None = None,
                  max_depth: float | None = None) -> PointCloud:
        """The valid pixels as a coloured point cloud in the rectified left camera's frame (rig unit).

        XYZ by the rig's Q matrix (as `cv2.reprojectImageTo3D`), colours from `image` (white
        when the result carries none); ``.save("cloud.ply")`` writes it.
        """
        points, mask = disparity_to_points(self.disparity, self._geometry(rig).Q, valid=self.valid,
                                           min_depth=min_depth, max_depth=max_depth)
        colors = (np.full((len(points), 3), 255, np.uint8) if self.image is None
                  else np.asarray(self.image, np.uint8)[mask])
        return PointCloud(points, colors, mask)

    def confidence_image(self) -> np.ndarray:
        """The confidence as a uint8 HxW grey image (0 -> 0, 1 -> 255)."""
        return np.rint(np.clip(self.confidence, 0.0, 1.0) * 255).astype(np.uint8)

    def save(self, path: PathLike, *, kind: str | None = None, cmap: str = "turbo") -> Path:
        """Atomically write the result; returns the path.

        `kind` is "color" (the coloured disparity, any image extension), "raw" (the disparity
        values: .pfm, .npy, or .png as KITTI 16-bit) or "confidence" (8-bit grey image). When
        None it follows the extension: .pfm / .npy -> raw, anything else -> color.
        """
        if kind is None:
            kind = "raw" if Path(path).suffix.lower() in RAW_SUFFIXES else "color"
        if kind == "color":
            img = self.colorize(cmap)
            return save_image(path, img, text=png_text(self.metadata["color_range"]))
        if kind == "raw":
            return write_disparity(path, self.disparity, self.valid)
        if kind == "confidence":
            return save_image(path, self.confidence_image())
        raise ValueError(f"unknown save kind {kind!r}; use one of {', '.join(SAVE_KINDS)}")


# --------------------------------------------------------------------------- backend selection

def _is_onnx(model: Any) -> bool:
    return isinstance(model, (str, os.PathLike)) and Path(model).suffix.lower() == ".onnx"


def _request(precision: str, graph_args: dict[str, Any]) -> GraphRequest:
    return GraphRequest(graph_args["device"], precision, graph_args["threads"], graph_args["providers"],
                        graph_args["strict"])


def _weights_facts(info: Any) -> dict[str, Any]:
    return {"model": info.name, "weights_path": None if info.path is None else str(info.path),
            "weights_sha256": info.sha256, "random_init": info.random_init}


def _open_onnx(model: PathLike, *, backend: str, variant: str | None, iters: int | None, random_init: bool,
               precision: str, graph_args: dict[str, Any]) -> tuple[Backend, dict[str, Any]]:
    if backend != registry.AUTO and not registry.spec(backend).needs_graph:
        first, *others = registry.graph_backends()
        raise BackendError(f"{model} is an exported ONNX graph, which only {first} runs (or {', '.join(others)}); "
                           f"use backend='auto', {', '.join(repr(r) for r in (first, *others))}, or pass the "
                           f"checkpoint (.pt) to use {backend}")
    if random_init:
        raise BackendError(f"random_init does not apply to {model}: an ONNX graph carries its own weights")
    kind = (auto_backend(graph_args["device"], graph=True, random_init=False, providers=graph_args["providers"])
            if backend == "auto" else backend)
    impl = registry.open_graph(kind, Path(model), _request(precision, graph_args))
    for key, want in (("variant", variant), ("iters", iters)):
        if want is not None and impl.meta.get(key) != want:
            raise BackendError(f"{model} was exported with {key}={impl.meta.get(key)!r}, not {want!r}; "
                               f"re-export the checkpoint with that {key}, or drop {key}")
    return impl, {"model": str(model), "weights_path": None}


def _export_random(net: Any, workdir: Path, info: Any) -> Path:
    from .export import export_onnx

    path = workdir / "random_init.onnx"
    _LOG.info("exporting the random-init %s model to ONNX (this can take a few minutes)", info.variant)
    export_onnx(net, path, dynamic=True, weights_sha256=None, iters=info.iters, random_init=True)
    return path


def _graph_of(net: Any, info: Any, workdir: Path) -> Path:
    """The exported graph of `net`: verified from the cache for trained weights, in `workdir` for random ones."""
    if info.random_init:
        return _export_random(net, workdir, info)
    from .export import cached_graph

    return cached_graph(net, weights_sha256=info.sha256, variant=info.variant, iters=info.iters)


def _shipped_graph(model: PathLike, *, backend: str, iters: int | None, random_init: bool, precision: str,
                   graph_args: dict[str, Any]) -> dict[str, Any] | None:
    """The manifest entry of `model` when its exported graph (listed in the entry) is to run instead
    of its checkpoint: not for backend='torch', random weights or another IR iteration count, and
    under "auto" only where auto would not pick torch anyway, unless torch is not installed."""
    from .weights import graph_entry

    if random_init or (backend != "auto" and not registry.spec(backend).needs_graph):
        return None
    entry = graph_entry(model)
    if entry is None or iters not in (None, entry["graph"]["iters"]):
        return None
    if backend == "auto":
        kind = auto_backend(graph_args["device"], graph=False, random_init=False, precision=precision,
                            providers=graph_args["providers"])
        if not registry.spec(kind).needs_graph and registry.installed(registry.spec(kind)):
            return None
    return entry


def _open_shipped_graph(entry: dict[str, Any], *, backend: str, variant: str | None, precision: str,
                        graph_args: dict[str, Any]) -> tuple[Backend, dict[str, Any]]:
    """Run `entry`'s exported graph, verified against the manifest (size, sha256) and its metadata
    against the entry's checkpoint."""
    from .weights import check_graph_metadata, fetch_graph

    path = fetch_graph(entry)
    impl, _ = _open_onnx(path, backend=backend, variant=variant, iters=None, random_init=False, precision=precision,
                         graph_args=graph_args)
    check_graph_metadata(impl.meta, entry, path)
    return impl, {"model": entry["name"], "weights_path": None, "weights_sha256": entry["sha256"],
                  "random_init": False}


def _torch_purpose(model: PathLike, backend: str, iters: int | None, random_init: bool) -> str:
    """What needs torch when a checkpoint runs without its exported graph (for the missing-torch error)."""
    if backend == "torch":
        return "backend='torch'"
    if random_init:
        return "random_init=True (an untrained model is built in torch)"
    if iters is not None:
        return (f"running {model!r} with iters={iters} (an exported graph has its iteration count fixed; "
                "`litematch weights list --json` shows the shipped graph's)")
    return (f"running the checkpoint {model!r} (its manifest entry lists no exported graph; pass an exported "
            ".onnx graph to run without torch)")


def _open_checkpoint(model: PathLike, *, backend: str, variant: str | None, iters: int | None, random_init: bool,
                     precision: str, graph_args: dict[str, Any]) -> tuple[Backend, dict[str, Any]]:
    shipped = _shipped_graph(model, backend=backend, iters=iters, random_init=random_init, precision=precision,
                             graph_args=graph_args)
    if shipped is not None:
        return _open_shipped_graph(shipped, backend=backend, variant=variant, precision=precision,
                                   graph_args=graph_args)
    require("torch", _torch_purpose(model, backend, iters, random_init))
    from .backends import GraphLoadError
    from .backends.torch_backend import TorchBackend
    from .weights import load_model

    device, threads = graph_args["device"], graph_args["threads"]
    if backend != "auto":
        registry.preflight(backend, device)
    kind = (auto_backend(device, graph=False, random_init=random_init, precision=precision,
                         providers=graph_args["providers"]) if backend == "auto" else backend)
    net, info = load_model(model, variant=variant, iters=iters, random_init=random_init)
    facts = _weights_facts(info)
    if not registry.spec(kind).needs_graph:
        return TorchBackend(net, device, threads, precision), facts
    with tempfile.TemporaryDirectory(prefix="litematch-") as workdir:
        try:
            graph = _graph_of(net, info, Path(workdir))
        except Exception as e:       # exporting can fail in many torch/onnx ways; auto falls back to torch
            if backend != "auto":
                raise BackendError(f"exporting {info.name} to ONNX failed ({type(e).__name__}: {e}); "
                                   "use backend='torch'") from e
            warn(f"could not export {info.name} to ONNX ({type(e).__name__}: {e}); using the torch backend")
            return TorchBackend(net, device, threads, precision), facts
        try:
            return registry.open_graph(kind, graph, _request(precision, graph_args)), facts
        except GraphLoadError as e:  # verified yet unreadable to the runtime: rebuild it once
            if info.random_init:
                raise
            from .cache import discard, record_path, warn_discarded

            warn_discarded("ONNX graph", graph, str(e), "exporting the checkpoint again")
            discard(graph, record_path(graph))
            graph = _graph_of(net, info, Path(workdir))
            return registry.open_graph(kind, graph, _request(precision, graph_args)), facts


# --------------------------------------------------------------------------- the matcher

class StereoMatcher:
    """Stereo disparity from a rectified image pair, on torch or onnxruntime.

    `model` is a manifest name or alias ("base", "ir", ...), a checkpoint path (.pt) or an
    exported graph (.onnx). `backend` is "auto", "torch" or "onnxruntime". `device` is "cpu"
    or "cuda"; for onnxruntime it picks the default `providers` ("cuda" -> CUDA, falling
    back to CPU with a warning unless `strict_providers`). `variant`, when given, must match
    the model; `iters` sets the IR iteration count. `threads` sets the intra-op thread count.
    ``random_init=True`` runs an untrained model of `model`'s architecture (a loud warning
    is emitted on the first prediction). One matcher may be shared by many threads.
    """

    def __init__(self, model: PathLike = "base", *, backend: str = "auto", device: str = "cpu",
                 variant: str | None = None, iters: int | None = None, precision: str = "auto",
                 providers: str | Sequence[str] | None = None, threads: int | None = None,
                 strict_providers: bool = False, random_init: bool = False):
        from .backends import check_precision

        registry.spec(backend) if backend != registry.AUTO else None      # unknown names: a clear error
        precision = check_precision(precision, PRECISIONS, "StereoMatcher")
        common = {"backend": backend, "variant": variant, "iters": iters, "random_init": random_init,
                  "precision": precision,
                  "graph_args": {"device": device, "threads": threads, "providers": providers,
                                 "strict": strict_providers}}
        opener = _open_onnx if _is_onnx(model) else _open_checkpoint
        impl, facts = opener(model, **common)
        self._setup(impl, facts)

    @classmethod
    def from_backend(cls, backend: Backend, **facts: Any) -> "StereoMatcher":
        """A matcher over any `Backend`; `facts` (model, weights_sha256, random_init, ...) go into metadata."""
        self = cls.__new__(cls)
        self._setup(backend, facts)
        return self

    def _setup(self, backend: Backend, facts: dict[str, Any]) -> None:
        self.backend = backend
        self._facts = dict(facts)
        self._warned = not self.info["random_init"]
        self._lock = threading.Lock()
        self._range_warned = False

    @property
    def info(self) -> dict[str, Any]:
        """Model and backend facts. The backend's are read now: torch's thread count is process-wide,
        so building another matcher with other `threads` changes this one's too."""
        return {"model": None, "variant": None, "iters": None, "weights_sha256": None, "random_init": False,
                **self.backend.describe(), **self._facts}

    def __repr__(self) -> str:
        i = self.info
        return f"StereoMatcher(model={i['model']!r}, backend={i['backend']!r}, device={i['device']!r})"

    def _range_checked(self, result: StereoResult, plan: Plan) -> StereoResult:
        """Record the share of valid pixels at the network's range limit in the metadata, and warn
        once per matcher when it is noticeable (see `litematch_sdk.disparity_range`)."""
        max_disp, disp_bins = disparity_limit(self.backend)
        check = check_range(result.disparity, result.valid, max_disp=max_disp, disp_bins=disp_bins,
                            scale=plan.scale)
        result.metadata["disparity_range"] = check.as_dict()
        message = check.warning()
        with self._lock:
            if message is None or self._range_warned:
                return result
            self._range_warned = True
        warn(message, DisparityRangeWarning)
        return result

    def _warn_untrained(self) -> None:
        with self._lock:
            if self._warned:
                return
            self._warned = True
        warn(UNTRAINED_WARNING, UserWarning)

    def plan(self, size: tuple[int, int], *, scale: float | None = None, max_side: int | None = None) -> Plan:
        """The sizes a prediction on an image of `size` (height, width) goes through."""
        b = self.backend
        return make_plan(size, multiple=b.pad_multiple, min_side=b.min_side, fixed=b.fixed_size,
                         scale=scale, max_side=max_side)

    def predict(self, left: ImageSource, right: ImageSource, *, scale: float | None = None,
                max_side: int | None = None, bgr: bool = False, rig: "StereoRig | None" = None,
                lr_check: float | None = None, min_confidence: float | None = None,
                speckle_size: int | None = None,
                value_range: tuple[float, float] | None = None) -> StereoResult:
        """Disparity of a rectified pair (paths, numpy arrays or PIL images; see `io.load_image`).
        ARRAYS ARE TAKEN AS RGB: pass ``bgr=True`` for OpenCV (cv2.imread) arrays, else the disparity is wrong.

        `scale` (e.g. 0.5) or `max_side` (longest side limit) resizes the pair before the
        network; the outputs come back at the input size, disparity in input pixels. `rig` (a
        `litematch_sdk.camera.StereoRig`) rectifies a raw pair first. `lr_check` (px),
        `min_confidence` (0..1) and `speckle_size` (px) mark untrusted pixels invalid
        (`litematch_sdk.validity`; `lr_check` runs the network again on the mirrored pair). `bgr`
        declares array inputs to be in OpenCV's BGR order; `value_range` (low, high) the range
        of their values (else decided once for the pair, see `stereo_input.load_pair`). A size
        whose estimated memory does not fit is refused first (`memory.MemoryLimitError`).
        Disparities that are not finite or not in [0, width) are marked invalid and counted in
        the metadata (`output_checks.screen_outputs`).
        """
        options = ValidityOptions(lr_check, min_confidence, speckle_size)
        if rig is not None or options.active:
            from .trusted import predict_trusted

            return predict_trusted(self, left, right, rig=rig, options=options, bgr=bgr, value_range=value_range,
                                   scale=scale, max_side=max_side)
        self._warn_untrained()
        t0 = time.perf_counter()
        lt, rt, plan = self._inputs(left, right, scale, max_side, bgr, value_range)
        t1 = time.perf_counter()
        disp, conf = self.backend.run(lt, rt)
        return self._finish(disp, conf, plan, t0, t1, time.perf_counter())

    def _finish(self, disp: np.ndarray, conf: np.ndarray, plan: Plan, t0: float, t1: float, t2: float,
                batch: int = 1) -> StereoResult:
        """One pair's (1,1,h,w) network outputs as a result at the input size; `t0`..`t2` are when
        its input preparation started and ended and when the model finished (a run of `batch` pairs)."""
        d, c, valid, flags = screen_outputs(from_network(disp, plan, disparity=True),
                                            from_network(conf, plan, disparity=False))
        t3 = time.perf_counter()
        latency = {"preprocess": t1 - t0, "model": (t2 - t1) / batch, "postprocess": t3 - t2}
        latency["total"] = sum(latency.values())
        meta = {**self.info, "input_size": plan.input_size, "network_size": plan.net_size,
                "padded_size": plan.padded_size, "scale": plan.scale, "batch": batch, **flags,
                "latency_ms": {k: v * 1e3 for k, v in latency.items()}}
        return self._range_checked(StereoResult(disparity=d, confidence=c, valid=valid, metadata=meta), plan)

    def _check_memory(self, plan: Plan) -> None:
        b = self.backend
        check_memory(plan.input_size, plan.padded_size, multiple=b.pad_multiple, min_side=b.min_side)

    def _inputs(self, left: ImageSource, right: ImageSource, scale: float | None, max_side: int | None,
                bgr: bool, value_range: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray, Plan]:
        sizes = peek_size(left), peek_size(right)
        if None not in sizes and sizes[0] == sizes[1]:          # check before decoding anything
            self._check_memory(self.plan(sizes[0], scale=scale, max_side=max_side))
        try:
            l_img, r_img = load_pair(left, right, bgr=bgr, value_range=value_range)
        except MemoryError:
            raise MemoryLimitError("ran out of memory decoding the images; shrink the image files first") from None
        if l_img.shape != r_img.shape:
            raise ValueError(f"left image is {l_img.shape[1]}x{l_img.shape[0]} (WxH) but right image is "
                             f"{r_img.shape[1]}x{r_img.shape[0]}; a rectified stereo pair has one size: "
                             "resize or crop them to match")
        plan = self.plan(l_img.shape[:2], scale=scale, max_side=max_side)
        if sizes[0] is None:
            self._check_memory(plan)
        return to_network(l_img, plan), to_network(r_img, plan), plan

    def predict_batch(self, pairs: Iterable[tuple[ImageSource, ImageSource]], *, progress: bool = False,
                      batch_size: int = 1, **kw: Any) -> Iterator[StereoResult]:
        """Predict each (left, right) pair, streaming: a pair is read only when its turn comes, and
        results come in input order. `kw` goes to `predict`; with `progress` a bar is drawn on stderr.

        `batch_size` N > 1 runs up to N consecutive pairs of one network size in one forward pass
        where the backend takes a batch (torch; a graph exported with ``--dynamic-batch``) and no
        `rig` or validity option is given; otherwise pairs run one by one. Its throughput gain on
        a CPU has not been measured yet.
        """
        import click

        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
        if getattr(self.backend, "max_batch", 1) is not None or set(kw) - set(BATCHABLE_OPTIONS):
            batch_size = 1                   # a graph of fixed batch, or per-pair extra passes
        pending: list[_Prepared] = []
        with click.progressbar(pairs, label="stereo", file=sys.stderr, hidden=not progress) as bar:
            for left, right in bar:
                if batch_size == 1:
                    yield self.predict(left, right, **kw)
                    continue
                self._warn_untrained()
                t0 = time.perf_counter()
                lt, rt, plan = self._inputs(left, right, **{**BATCHABLE_OPTIONS, **kw})
                item = _Prepared(lt, rt, plan, t0, time.perf_counter())
                if pending and pending[0].left.shape != lt.shape:
                    yield from self._run_batch(pending)
                    pending = []
                pending.append(item)
                if len(pending) == batch_size:
                    yield from self._run_batch(pending)
                    pending = []
            yield from self._run_batch(pending)

    def _run_batch(self, items: list[_Prepared]) -> Iterator[StereoResult]:
        """One forward pass over `items` (network inputs of one size), then each pair's result."""
        if not items:
            return
        t1 = time.perf_counter()
        disp, conf = self.backend.run(np.concatenate([i.left for i in items]),
                                      np.concatenate([i.right for i in items]))
        model = time.perf_counter() - t1
        for k, i in enumerate(items):
            yield self._finish(disp[k:k + 1], conf[k:k + 1], i.plan, i.t0, i.t1, i.t1 + model, batch=len(items))


@dataclass(frozen=True, eq=False)
class _Prepared:
    """One pair's network inputs in a batch being gathered; `t0`, `t1` bound its preparation."""

    left: np.ndarray
    right: np.ndarray
    plan: Plan
    t0: float
    t1: float
