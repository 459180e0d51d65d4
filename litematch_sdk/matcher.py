"""`StereoMatcher`: one ``predict()`` over the PyTorch and onnxruntime backends.

    from litematch_sdk import StereoMatcher
    matcher = StereoMatcher("base")                       # manifest name, .pt checkpoint or .onnx graph
    result = matcher.predict("left.png", "right.png")
    result.save("disparity.png")                          # coloured; .pfm / .npy write the raw values

Backend "auto" runs onnxruntime when a graph is available: the model was given as ``.onnx``,
or its trained weights were exported once into ``<home>/onnx/<key>.onnx`` (``<home>`` as in
`litematch_sdk.weights.home_dir`: ``$LITEMATCH_HOME``, else ``~/.cache/litematch``). Otherwise,
and always for random-init weights (never cached), it runs torch.

Input rules: left and right must have the same size, and each side must be at least the
model's minimum side (`litematch_sdk.config.MIN_SIDE`, 32 px) both before and after the
optional ``scale`` / ``max_side`` resize. The pair is padded on the right and bottom (edge
replication) to the model's pad multiple and the outputs are cropped back exactly.
"""
from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import __version__
from .backends import Backend, BackendError
from .io import load_image, save_image, write_disparity
from .memory import MemoryLimitError, check_memory
from .output_checks import screen_outputs
from .pointcloud import PointCloud, disparity_to_depth, disparity_to_points
from .preprocess import Plan, from_network, make_plan, to_network
from .stereo_input import load_pair, peek_size
from .validity import ValidityOptions
from .disparity_range import DisparityRangeWarning, check_range, disparity_limit
from .viz import ColorRange, Style, Tick, apply_range, color_range, panel, png_text, with_colorbar

if TYPE_CHECKING:
    from .camera import Rectification, StereoRig

PathLike = str | os.PathLike
ImageSource = Any            # a path, a numpy array or a PIL image: see litematch_sdk.io.load_image
BACKENDS = ("auto", "torch", "onnxruntime")
SAVE_KINDS = ("color", "raw", "confidence")
RAW_SUFFIXES = (".pfm", ".npy")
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
        disparity, or in metres of depth (through `to_depth`) when `fx` and `baseline` are given.
        """
        rng = color_range(self.disparity, self.valid, vmin=vmin, vmax=vmax, cmap=cmap)
        self.metadata["color_range"] = rng.as_dict()
        img = apply_range(self.disparity, rng, self.valid)
        if not colorbar:
            return img
        if fx is None and baseline is None:
            return with_colorbar(img, rng)
        return with_colorbar(img, rng, self._depth_ticks(rng, fx, baseline), title="m")

    def _depth_ticks(self, rng: ColorRange, fx: float | None, baseline: float | None) -> list[Tick]:
        """Round depths (2 significant digits) at their disparities in `rng`, for a bar in metres;
        the depths come from `to_depth`, the one disparity-to-depth conversion."""
        if fx is None or baseline is None:
            raise ValueError("a colour bar in metres needs both fx (focal length, px) and baseline (m)")
        lo, hi = sorted((rng.vmin, rng.vmax))
        column = np.linspace(hi, max(lo, hi / 50, 1e-6), 512, dtype=np.float32)[None, :]   # decreasing
        depth = StereoResult(column, column, column > 0).to_depth(fx, baseline)[0]           # increasing
        ticks: dict[str, float] = {}
        for d in np.linspace(column[0, 0], column[0, -1], 7):
            z = float(np.interp(d, column[0, ::-1], depth[::-1]))
            z = round(z, 1 - int(np.floor(np.log10(z))))
            ticks.setdefault(f"{z:g}", float(np.interp(z, depth, column[0])))
        return [(pos, label) for label, pos in ticks.items()]

    def panel(self, left: ImageSource, cmap: str = "turbo", vmin: float | None = None, vmax: float | None = None,
              *, fx: float | None = None, baseline: float | None = None) -> np.ndarray:
        """A report figure (uint8 RGB): the left image, the disparity with its bar (px), the
        confidence with its bar, and with `fx` and `baseline` the depth with its bar (m, near in
        the warm colours); the ranges go into ``metadata["color_range"]`` / ``["depth_color_range"]``."""
        left_rgb = load_image(left)
        if left_rgb.shape[:2] != self.disparity.shape:
            raise ValueError(f"the left image is {left_rgb.shape[1]}x{left_rgb.shape[0]} (WxH) but the disparity "
                             f"{self.disparity.shape[1]}x{self.disparity.shape[0]}; pass this prediction's left image")
        tiles = [("left", left_rgb), ("disparity (px)", self.colorize(cmap, vmin, vmax, colorbar=True)),
                 ("confidence", with_colorbar(apply_range(self.confidence, CONFIDENCE_RANGE), CONFIDENCE_RANGE))]
        if fx is not None or baseline is not None:
            if fx is None or baseline is None:
                raise ValueError("the depth tile needs both fx (focal length, px) and baseline (m)")
            depth = self.to_depth(fx, baseline)
            near_far = color_range(depth, cmap=cmap)
            rng = ColorRange(near_far.vmax, near_far.vmin, cmap, "m", "depth")       # near gets the warm end
            self.metadata["depth_color_range"] = rng.as_dict()
            tiles.append(("depth (m)", with_colorbar(apply_range(depth, rng), rng)))
        return panel(tiles, columns=2 if len(tiles) == 4 else 3)

    def render(self, style: Style, left: ImageSource | None = None) -> np.ndarray:
        """The picture `style` asks for: the panel (needs `left`) or the coloured disparity."""
        if style.panel:
            if left is None:
                raise ValueError("the panel shows the left image: pass left=")
            return self.panel(left, style.cmap, style.vmin, style.vmax, fx=style.fx, baseline=style.baseline)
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


def onnx_cache_dir() -> Path:
    """Where exported graphs of trained weights are cached: ``<home>/onnx``."""
    from .weights import home_dir

    return home_dir() / "onnx"


def onnx_cache_key(weights_sha256: str, variant: str, iters: int | None) -> str:
    """sha256 of weights sha256 + variant + iters + SDK version."""
    return hashlib.sha256(f"{weights_sha256}|{variant}|{iters}|{__version__}".encode()).hexdigest()


def _default_providers(providers: str | Sequence[str] | None, device: str) -> str | Sequence[str]:
    if providers is not None:
        return providers
    kind = str(device).split(":")[0]
    if kind not in ("cpu", "cuda"):
        raise BackendError(f"device {device!r} is not supported; use 'cpu' or 'cuda'")
    return kind


def _export(net: Any, path: Path, info: Any) -> None:
    from .export import export_onnx

    _LOG.info("exporting %s to ONNX at %s (once; this can take a few minutes)", info.name, path)
    export_onnx(net, path, dynamic=True, weights_sha256=info.sha256, iters=info.iters,
                random_init=info.random_init)


def _graph_for(net: Any, info: Any, workdir: Path) -> Path:
    """The exported graph of `net`: cached for trained weights, a file in `workdir` for random ones."""
    if info.random_init:
        path = workdir / "random_init.onnx"
    else:
        path = onnx_cache_dir() / f"{onnx_cache_key(info.sha256, info.variant, info.iters)}.onnx"
        if path.is_file():
            return path
        path.parent.mkdir(parents=True, exist_ok=True)
    _export(net, path, info)        # export_onnx writes atomically
    return path


def _has_onnxruntime() -> bool:
    return importlib.util.find_spec("onnxruntime") is not None


def _weights_facts(info: Any) -> dict[str, Any]:
    return {"model": info.name, "weights_path": None if info.path is None else str(info.path),
            "weights_sha256": info.sha256, "random_init": info.random_init}


def _open_onnx(model: PathLike, *, backend: str, variant: str | None, iters: int | None, random_init: bool,
               ort_args: tuple[Any, ...]) -> tuple[Backend, dict[str, Any]]:
    from .backends.ort_backend import OrtBackend

    if backend == "torch":
        raise BackendError(f"{model} is an exported ONNX graph, which only onnxruntime runs; use "
                           "backend='auto' or 'onnxruntime', or pass the checkpoint (.pt) to use torch")
    if random_init:
        raise BackendError(f"random_init does not apply to {model}: an ONNX graph carries its own weights")
    ort = OrtBackend(model, *ort_args)
    for key, want in (("variant", variant), ("iters", iters)):
        if want is not None and ort.meta.get(key) != want:
            raise BackendError(f"{model} was exported with {key}={ort.meta.get(key)!r}, not {want!r}; "
                               f"re-export the checkpoint with that {key}, or drop {key}")
    return ort, {"model": str(model), "weights_path": None}


def _open_checkpoint(model: PathLike, *, backend: str, device: str, variant: str | None, iters: int | None,
                     random_init: bool, threads: int | None,
                     ort_args: tuple[Any, ...]) -> tuple[Backend, dict[str, Any]]:
    from .backends.ort_backend import OrtBackend, import_onnxruntime
    from .backends.torch_backend import TorchBackend, torch_device
    from .weights import load_model

    if backend == "onnxruntime":
        import_onnxruntime()
    elif backend == "torch":
        torch_device(device)
    net, info = load_model(model, variant=variant, iters=iters, random_init=random_init)
    facts = _weights_facts(info)
    if backend == "torch" or (backend == "auto" and (info.random_init or not _has_onnxruntime())):
        return TorchBackend(net, device, threads), facts
    with tempfile.TemporaryDirectory(prefix="litematch-") as workdir:
        try:
            graph = _graph_for(net, info, Path(workdir))
        except Exception as e:       # exporting can fail in many torch/onnx ways; auto falls back to torch
            if backend == "onnxruntime":
                raise BackendError(f"exporting {info.name} to ONNX failed ({type(e).__name__}: {e}); "
                                   "use backend='torch'") from e
            warnings.warn(f"could not export {info.name} to ONNX ({type(e).__name__}: {e}); "
                          "using the torch backend", stacklevel=3)
            return TorchBackend(net, device, threads), facts
        return OrtBackend(graph, *ort_args), facts      # the session holds the graph; workdir may go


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
                 variant: str | None = None, iters: int | None = None,
                 providers: str | Sequence[str] | None = None, threads: int | None = None,
                 strict_providers: bool = False, random_init: bool = False):
        if backend not in BACKENDS:
            raise BackendError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
        ort_args = (_default_providers(providers, device) if backend != "torch" else None,
                    threads, strict_providers)
        common = {"backend": backend, "variant": variant, "iters": iters, "random_init": random_init,
                  "ort_args": ort_args}
        if _is_onnx(model):
            impl, facts = _open_onnx(model, **common)
        else:
            impl, facts = _open_checkpoint(model, device=device, threads=threads, **common)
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
        warnings.warn(message, DisparityRangeWarning, stacklevel=3)
        return result

    def _warn_untrained(self) -> None:
        with self._lock:
            if self._warned:
                return
            self._warned = True
        warnings.warn(UNTRAINED_WARNING, UserWarning, stacklevel=3)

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
        t2 = time.perf_counter()
        d, c, valid, flags = screen_outputs(from_network(disp, plan, disparity=True),
                                            from_network(conf, plan, disparity=False))
        t3 = time.perf_counter()
        latency = {"preprocess": t1 - t0, "model": t2 - t1, "postprocess": t3 - t2, "total": t3 - t0}
        meta = {**self.info, "input_size": plan.input_size, "network_size": plan.net_size,
                "padded_size": plan.padded_size, "scale": plan.scale, **flags,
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
                      **kw: Any) -> Iterator[StereoResult]:
        """Predict each (left, right) pair in turn, lazily; `kw` goes to `predict`.

        With `progress`, a progress bar is drawn on stderr.
        """
        import click

        items = list(pairs)
        with click.progressbar(items, label="stereo", file=sys.stderr, hidden=not progress) as bar:
            for left, right in bar:
                yield self.predict(left, right, **kw)
