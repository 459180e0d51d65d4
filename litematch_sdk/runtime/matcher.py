"""`StereoMatcher`: one ``predict()`` over the PyTorch, onnxruntime and OpenVINO backends.

    from litematch_sdk import StereoMatcher
    matcher = StereoMatcher("base")                       # manifest name, .pt checkpoint or .onnx graph
    result = matcher.predict("left.png", "right.png")
    result.save("disparity.png")                          # coloured; .pfm / .npy write the raw values

Backend "auto" runs, on CPU, OpenVINO if installed, else onnxruntime, else torch; on CUDA,
onnxruntime with its CUDA/TensorRT providers, else torch (`litematch_sdk.backends.registry`). How
the model is found and opened is `litematch_sdk.runtime.opening`; the result is `litematch_sdk.runtime.result`.

Input rules: left and right must have the same size, and each side must be at least the
model's minimum side (`litematch_sdk.core.config.MIN_SIDE`, 32 px) both before and after the
optional ``scale`` / ``max_side`` resize. The pair is decoded once (float32, never rounded), its
memory estimate checked from the image headers first, rectified by a ``rig`` when given, and padded
on the right and bottom (edge replication) to the model's pad multiple; the outputs are cropped
back exactly. The validity filters (`litematch_sdk.runtime.validity`) only remove pixels.
"""
from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ..backends import Backend, registry
from ..backends.planning import OpenRequest, PathLike
from ..core.caller import warn
from ..io.stereo_input import load_pair, peek_size
from .disparity_range import DisparityRangeWarning, check_range, disparity_limit, fitting_scale
from .local_search import local_search
from .memory import MemoryLimitError, check_memory
from .opening import open_backend
from .options import PredictOptions
from .preprocess import Plan, from_network, make_plan, to_network
from .result import ImageSource, StereoResult
from .screening import screen_outputs
from .validity import ValidityOptions
from .views import CHECK_BELOW, CHECK_SIDE, SwappedViewsWarning, swap_check, swap_warning

if TYPE_CHECKING:
    from ..camera import Rectification, StereoRig

#: What ``backend=`` accepts, from the backend table (`litematch_sdk.backends.registry`).
BACKENDS = registry.choices()
UNTRAINED_WARNING = ("LiteMatch is running with UNTRAINED random weights: its disparity maps are meaningless. "
                     "Load a trained checkpoint (see `litematch weights list`) for real results.")


@dataclass(frozen=True)
class MatcherSpec(OpenRequest):
    """How to build a `StereoMatcher` (its constructor's arguments, the fields of `OpenRequest`), frozen:
    the one factory every front end uses (``spec.build()``), picklable to Ray workers. `model` must be
    readable where the matcher is built: a manifest name registered there, or a checkpoint / ``.onnx``
    graph path."""

    def build(self, threads: int | None = None) -> StereoMatcher:
        """The matcher; `threads` overrides the spec's (a Ray actor's CPU share)."""
        return StereoMatcher(self.model, backend=self.backend, device=self.device, variant=self.variant,
                             iters=self.iters, precision=self.precision, providers=self.providers,
                             threads=self.threads if threads is None else threads,
                             strict_providers=self.strict_providers, random_init=self.random_init)


class StereoMatcher:
    """Stereo disparity from a rectified image pair, on OpenVINO, onnxruntime or PyTorch.

    `model` is a manifest name or alias ("base", "ir", ...), a checkpoint path (.pt) or an
    exported graph (.onnx). `backend` is "auto" (see
    `litematch_sdk.backends.registry.auto_backend`), "openvino", "onnxruntime" or "torch". `device` is "cpu"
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
        impl, facts = open_backend(OpenRequest(model, backend, device, variant, iters, precision, providers, threads,
                                               strict_providers, random_init))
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
        info = self.info              # only a trained model's confidence tells the orders apart
        self._checks_swap = bool(info["weights_sha256"]) and not info["random_init"]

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
        once per matcher when it is noticeable (see `litematch_sdk.runtime.disparity_range`)."""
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

    def plan(self, size: tuple[int, int], *, scale: float | None = None, max_side: int | None = None,
             max_disparity: float | None = None) -> Plan:
        """The sizes a prediction on an image of `size` (height, width) goes through; `max_disparity`
        (input px) shrinks the pair until that disparity fits the network's range (with `max_side`, the
        smaller of the two factors; not with `scale`)."""
        b = self.backend
        if max_disparity is not None:
            if scale is not None:
                raise ValueError("pass either scale or max_disparity (which picks the scale), not both")
            scale = fitting_scale(max_disparity, *disparity_limit(b))
            if max_side is not None:
                scale = min(scale, max_side / max(size))
            max_side = None
        return make_plan(size, multiple=b.pad_multiple, min_side=b.min_side, fixed=b.fixed_size,
                         scale=scale, max_side=max_side)

    def predict(self, left: ImageSource, right: ImageSource, options: PredictOptions | None = None, *,
                scale: float | None = None, max_side: int | None = None, bgr: bool = False,
                rig: "StereoRig | None" = None, lr_check: float | None = None, min_confidence: float | None = None,
                speckle_size: int | None = None, value_range: tuple[float, float] | None = None,
                max_disparity: float | None = None, swap: bool = False, local_search: bool = False) -> StereoResult:
        """Disparity of a rectified pair (paths, numpy arrays or PIL images; see `io.load_image`).
        ARRAYS ARE TAKEN AS RGB: pass ``bgr=True`` for OpenCV (cv2.imread) arrays, else the disparity is wrong.

        `scale` (e.g. 0.5) or `max_side` (longest side limit) resizes the pair before the
        network; the outputs come back at the input size, disparity in input pixels. `max_disparity`
        (input px) picks the scale at which that disparity fits the network's range (192 px at full
        size: `disparity_range.fitting_scale`), recorded in ``metadata["max_disparity"]``. `swap`
        exchanges the views (a pair given right first; a low-confidence result checks both orders
        at a small size and warns when they look swapped: `litematch_sdk.runtime.views`). `rig` (a
        `litematch_sdk.camera.StereoRig`) rectifies a raw pair first. `lr_check` (px),
        `min_confidence` (0..1) and `speckle_size` (px) mark untrusted pixels invalid
        (`litematch_sdk.runtime.validity`; `lr_check` runs the network again on the mirrored pair). `bgr`
        declares array inputs to be in OpenCV's BGR order; `value_range` (low, high) the range
        of their values (else decided once for the pair, see `stereo_input.load_pair`). A size
        whose estimated memory does not fit is refused first (`memory.MemoryLimitError`).
        Disparities that are not finite or not in [0, width) are marked invalid and counted in
        the metadata (`screening.screen_outputs`). `local_search` (for a model without a learned
        full-resolution stage, such as the IR starter) refines the disparity at the input's
        resolution against a census cost within +-4 px where its minimum is distinct
        (`runtime.local_search`; reported in ``metadata["local_search"]``). `options` (a `PredictOptions`) gives all of
        these at once, as the CLI, video, Ray and serve do; it does not mix with the keywords.
        """
        given = (scale, max_side, rig, lr_check, min_confidence, speckle_size, value_range, max_disparity)
        if options is None:
            options = PredictOptions(scale, max_side, bgr, rig, lr_check, min_confidence, speckle_size, value_range,
                                     max_disparity=max_disparity, swap=swap, local_search=local_search)
        elif bgr or swap or local_search or any(v is not None for v in given):
            raise TypeError("give predict's options either as a PredictOptions or as keywords, not both")
        return self._predict(left, right, options)

    def _predict(self, left: ImageSource, right: ImageSource, o: PredictOptions) -> StereoResult:
        rig = o.rig
        options = ValidityOptions(o.lr_check, o.min_confidence, o.speckle_size)
        self._warn_untrained()
        if o.swap:
            left, right = right, left
        t0 = time.perf_counter()
        l_img, r_img, plan, geometry = self._decode(left, right, o.scale, o.max_side, o.bgr, o.value_range, rig,
                                                    o.max_disparity)
        lt, rt = to_network(l_img, plan), to_network(r_img, plan)
        t1 = time.perf_counter()
        disp, conf = self.backend.run(lt, rt)
        result = self._finish(disp, conf, plan, t0, t1, time.perf_counter(), max_disparity=o.max_disparity)
        result.metadata["swapped_views"] = o.swap
        if o.local_search:
            result = self._searched(result, l_img, r_img)
        if self._checks_swap and float(result.confidence.mean()) < CHECK_BELOW:
            result.metadata["swap_check"] = self._swap_check(l_img, r_img)
        if rig is None and not options.active:
            return result
        return self._trusted(result, l_img, r_img, plan, options, rig, geometry)

    @staticmethod
    def _searched(result: StereoResult, l_img: np.ndarray, r_img: np.ndarray) -> StereoResult:
        """`result` with its valid pixels refined by the full-resolution local search (`runtime.local_search`);
        invalid ones are neither searched nor used as a neighbour's evidence."""
        t0 = time.perf_counter()
        searched, report = local_search(l_img, r_img, np.where(result.valid, result.disparity, np.nan))
        disp = np.where(result.valid, searched, result.disparity)
        latency = {**result.metadata["latency_ms"], "local_search": (time.perf_counter() - t0) * 1e3}
        latency["total"] = latency["total"] + latency["local_search"]
        meta = {**result.metadata, "local_search": report.as_dict(), "latency_ms": latency}
        return replace(result, disparity=disp, metadata=meta)

    def _swap_check(self, l_img: np.ndarray, r_img: np.ndarray) -> dict[str, float | bool]:
        """Both orders of the decoded pair at a longest side of `CHECK_SIDE`; warns when swapped looks right."""
        try:
            plan = self.plan(l_img.shape[:2], max_side=CHECK_SIDE)
        except ValueError:               # too small at that size for the model: no check
            return {"swapped": False}

        def confidence_of(a: np.ndarray, b: np.ndarray) -> float:
            conf = self.backend.run(to_network(a, plan), to_network(b, plan))[1]
            return float(np.nanmean(conf[0, 0, :plan.net_size[0], :plan.net_size[1]]))

        check = swap_check(confidence_of, l_img, r_img)
        if check["swapped"]:
            warn(swap_warning(check), SwappedViewsWarning)
        return check

    def _trusted(self, result: StereoResult, l_img: np.ndarray, r_img: np.ndarray, plan: Plan,
                 options: ValidityOptions, rig: "StereoRig | None", geometry: "Rectification | None") -> StereoResult:
        """`result` with the filters of `options` applied to `valid` and the (rectified) left view and
        geometry attached. The left-right check runs the network once more on the mirrored pair: with
        both views flipped left-right and swapped, the right view becomes a left view, so the network's
        disparity of that pair, flipped back, is the right view's disparity."""
        t0 = time.perf_counter()
        d_right = None
        if options.lr_check is not None:
            disp, conf = self.backend.run(to_network(_mirrored(r_img), plan), to_network(_mirrored(l_img), plan))
            d_right = screen_outputs(from_network(disp, plan, disparity=True),
                                     from_network(conf, plan, disparity=False))[0][:, ::-1]
        t1 = time.perf_counter()
        valid, report = options.apply(result.disparity, result.confidence, d_right)
        latency = {**result.metadata["latency_ms"], "mirrored": (t1 - t0) * 1e3,
                   "filters": (time.perf_counter() - t1) * 1e3}
        latency["total"] = latency["total"] + latency["mirrored"] + latency["filters"]
        meta = {**result.metadata, "validity": report, "rig": None if rig is None else rig.describe(),
                "latency_ms": latency}
        return replace(result, valid=valid & result.valid, image=np.clip(np.rint(l_img), 0, 255).astype(np.uint8),
                       rectification=geometry, metadata=meta)

    def _finish(self, disp: np.ndarray, conf: np.ndarray, plan: Plan, t0: float, t1: float, t2: float,
                batch: int = 1, max_disparity: float | None = None) -> StereoResult:
        """One pair's (1,1,h,w) network outputs as a result at the input size; `t0`..`t2` are when
        its input preparation started and ended and when the model finished (a run of `batch` pairs)."""
        d, c, valid, flags = screen_outputs(from_network(disp, plan, disparity=True),
                                            from_network(conf, plan, disparity=False))
        t3 = time.perf_counter()
        latency = {"preprocess": t1 - t0, "model": (t2 - t1) / batch, "postprocess": t3 - t2}
        latency["total"] = sum(latency.values())
        meta = {**self.info, "input_size": plan.input_size, "network_size": plan.net_size,
                "padded_size": plan.padded_size, "scale": plan.scale, "batch": batch, **flags,
                "max_disparity": None if max_disparity is None else {"asked_px": float(max_disparity),
                                                                     "scale": plan.scale},
                "latency_ms": {k: v * 1e3 for k, v in latency.items()}}
        return self._range_checked(StereoResult(disparity=d, confidence=c, valid=valid, metadata=meta), plan)

    def _check_memory(self, plan: Plan) -> None:
        b = self.backend
        check_memory(plan.input_size, plan.padded_size, multiple=b.pad_multiple, min_side=b.min_side)

    def _decode(self, left: ImageSource, right: ImageSource, scale: float | None, max_side: int | None,
                bgr: bool, value_range: tuple[float, float] | None, rig: "StereoRig | None" = None,
                max_disparity: float | None = None) -> tuple[np.ndarray, np.ndarray, Plan, "Rectification | None"]:
        """The pair decoded once as float32 RGB 0..255 (rectified by `rig`, no rounding), its plan and the
        rectified geometry; the memory estimate is checked from the image headers before decoding."""
        sizes = peek_size(left), peek_size(right)
        if None not in sizes and sizes[0] == sizes[1]:          # check before decoding anything
            self._check_memory(self.plan(sizes[0], scale=scale, max_side=max_side, max_disparity=max_disparity))
        try:
            l_img, r_img = load_pair(left, right, bgr=bgr, value_range=value_range)
        except MemoryError:
            raise MemoryLimitError("ran out of memory decoding the images; shrink the image files first") from None
        if l_img.shape != r_img.shape:
            fix = ("a rectified stereo pair has one size: resize or crop them to match" if rig is None
                   else f"both cameras of {rig.source} must give one size")
            raise ValueError(f"left image is {l_img.shape[1]}x{l_img.shape[0]} (WxH) but right image is "
                             f"{r_img.shape[1]}x{r_img.shape[0]}; {fix}")
        geometry = None
        if rig is not None:
            geometry = rig.rectification((l_img.shape[1], l_img.shape[0]))
            l_img, r_img = geometry.remap(l_img, r_img)
        plan = self.plan(l_img.shape[:2], scale=scale, max_side=max_side, max_disparity=max_disparity)
        if sizes[0] is None:
            self._check_memory(plan)
        return l_img, r_img, plan, geometry

    def predict_batch(self, pairs: Iterable[tuple[ImageSource, ImageSource]], options: PredictOptions | None = None,
                      *, progress: bool = False, batch_size: int = 1, **kw: Any) -> Iterator[StereoResult]:
        """Predict each (left, right) pair, streaming: a pair is read only when its turn comes, and
        results come in input order. `options` (or `kw`, predict's keywords) go to `predict`; with
        `progress` a bar is drawn on stderr.

        `batch_size` N > 1 runs up to N consecutive pairs of one network size in one forward pass
        where the backend takes a batch (torch; a graph exported with ``--dynamic-batch``) and no
        `rig` or validity option is given; otherwise pairs run one by one. Its throughput gain on
        a CPU has not been measured yet.
        """
        import click

        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
        if options is None:
            options = PredictOptions(**kw)
        elif kw:
            raise TypeError("give predict's options either as a PredictOptions or as keywords, not both")
        if getattr(self.backend, "max_batch", 1) is not None or not options.batchable:
            batch_size = 1                   # a graph of fixed batch, or per-pair extra passes
        pending: list[_Prepared] = []
        with click.progressbar(pairs, label="stereo", file=sys.stderr, hidden=not progress) as bar:
            for left, right in bar:
                if batch_size == 1:
                    yield self._predict(left, right, options)
                    continue
                self._warn_untrained()
                t0 = time.perf_counter()
                l_img, r_img, plan, _ = self._decode(left, right, options.scale, options.max_side, options.bgr,
                                                     options.value_range, None, options.max_disparity)
                lt, rt = to_network(l_img, plan), to_network(r_img, plan)
                item = _Prepared(lt, rt, plan, t0, time.perf_counter(), options.max_disparity)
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
            yield self._finish(disp[k:k + 1], conf[k:k + 1], i.plan, i.t0, i.t1, i.t1 + model, batch=len(items),
                               max_disparity=i.max_disparity)


@dataclass(frozen=True, eq=False)
class _Prepared:
    """One pair's network inputs in a batch being gathered; `t0`, `t1` bound its preparation."""

    left: np.ndarray
    right: np.ndarray
    plan: Plan
    t0: float
    t1: float
    max_disparity: float | None = None


def _mirrored(img: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(img[:, ::-1])
