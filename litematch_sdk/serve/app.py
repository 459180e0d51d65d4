"""The FastAPI application: routes, the inference call and its deadline.

Serving path: request -> `StereoMatcher` (loaded once at start-up) -> backend -> model/graph.
Everything CPU-heavy (decoding, the network, encoding) runs on the `InferencePool`; the event
loop only checks headers and limits, and reads model facts cached at start-up (never the
matcher's live `info`, which a backend may make wait for a running inference), so a full pool
never blocks health probes, metrics or a 503.
"""
from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from functools import partial
from importlib.resources import files
from typing import TYPE_CHECKING, Annotated, Any, Literal

from fastapi import Depends, FastAPI, File, Form, Request, UploadFile
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles

from .. import __version__
from ..runtime.matcher import StereoMatcher
from ..runtime.options import PredictOptions
from ..runtime.result import StereoResult
from ..runtime.viz import COLORMAPS
from . import errors
from .errors import ApiError
from .guard import DEADLINE_KEY, GuardMiddleware
from .metrics import CONTENT_TYPE, Metrics, MetricsMiddleware
from .models import describe
from .pool import InferencePool, QueueFull
from .render import MEDIA_TYPES, Quantity, Rendered, depth_of, disparity_of, render
from .settings import ServeSettings
from .uploads import decode_image, image_size

if TYPE_CHECKING:
    from ..camera import StereoRig

STATIC = files(__package__) / "static"
ROUTES = {"/", "/healthz", "/readyz", "/metrics", "/v1/models", "/v1/disparity", "/v1/depth", "/v1/openapi.json"}
#: The page's scripts and styles come from this server only; no CDN, no inline code.
PAGE_HEADERS = {"Content-Security-Policy": "default-src 'self'; img-src 'self' data: blob:; object-src 'none'; "
                                           "frame-ancestors 'none'; base-uri 'none'",
                "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer"}
ERROR_RESPONSES = {code: {"description": text, "content": {"application/json": {"example": {
    "error": {"code": name, "message": "what went wrong and how to fix it"}}}}}
    for code, name, text in ((401, "unauthorized", "API key missing or wrong"),
                             (413, "body_too_large", "request body over --max-body-mb"),
                             (422, "invalid_image", "bad image, option or size (over --max-pixels ...)"),
                             (503, "queue_full", "every inference slot is busy; see Retry-After"),
                             (504, "timeout", "no result within --timeout"))}


@dataclass
class PairForm:
    """The multipart fields shared by /v1/disparity and /v1/depth."""

    left: UploadFile
    right: UploadFile
    model: str | None
    iters: int | None
    scale: float | None
    max_side: int | None
    output: str
    cmap: str
    colorbar: bool
    confidence: bool


def pair_form(
    left: Annotated[UploadFile, File(description="left image (PNG, JPEG, BMP, TIFF, WebP, PPM)")],
    right: Annotated[UploadFile, File(description="right image, same size")],
    model: Annotated[str | None, Form(description="model name (GET /v1/models); default: the first")] = None,
    iters: Annotated[int | None, Form(ge=1, description="IR iterations; must equal the served model's")] = None,
    scale: Annotated[float | None, Form(gt=0, description="resize factor for the network, e.g. 0.5")] = None,
    max_side: Annotated[int | None, Form(ge=1, description="shrink so the longest side is at most this")] = None,
    output: Annotated[Literal["png", "npy", "pfm", "json"], Form()] = "png",
    cmap: Annotated[str, Form(description="colour map of the png")] = "turbo",
    colorbar: Annotated[bool, Form(description="draw a labelled colour bar under the png")] = False,
    confidence: Annotated[bool, Form(description="add the confidence map (output=json)")] = False,
) -> PairForm:
    return PairForm(left, right, model, iters, scale, max_side, output, cmap, colorbar, confidence)


#: The most characters of a client's value an error message repeats.
ECHO_CHARS = 64


def _echo(value: str) -> str:
    """`value` for an error message: its repr, cut to ECHO_CHARS (a 900 KB field is not sent back whole)."""
    return repr(value) if len(value) <= ECHO_CHARS else f"{value[:ECHO_CHARS]!r}... ({len(value)} characters)"


def _pick(kind: str, served: dict[str, Any], name: str | None, hint: str) -> tuple[str, Any]:
    """The served `kind` ("model", "rig") called `name`, or the first when None."""
    if not served:
        raise ApiError(422, f"no_{kind}", f"this server holds no {kind}; {hint}")
    name = name or next(iter(served))
    if name not in served:
        raise ApiError(422, f"unknown_{kind}", f"{kind} {_echo(name)} is not served here; choose one of "
                       f"{', '.join(served)} (GET /v1/models)")
    return name, served[name]


def _check_options(name: str, served: int | None, form: PairForm) -> None:
    """Refuse options the served model (`served`: its iteration count) cannot honour."""
    if form.iters is not None and served is None:
        raise ApiError(422, "invalid_option", f"model {name!r} has no iterations (iters is for the ir variant)")
    if form.iters is not None and form.iters != served:
        raise ApiError(422, "invalid_option", f"model {name!r} is served with iters={served}; the count is "
                       "fixed when the server starts (litematch serve --iters N)")
    if form.scale is not None and form.max_side is not None:
        raise ApiError(422, "invalid_option", "give either scale or max_side, not both")
    if form.cmap.lower() not in COLORMAPS:
        raise ApiError(422, "invalid_option", f"unknown colour map {_echo(form.cmap)}; choose one of "
                       f"{', '.join(sorted(COLORMAPS))}")
    if form.confidence and form.output != "json":
        raise ApiError(422, "invalid_option", f"confidence=true needs output=json; the {form.output} body holds "
                       "one map only")


def _check_pixels(matcher: StereoMatcher, size: tuple[int, int], form: PairForm, limit: int) -> None:
    try:
        plan = matcher.plan(size, scale=form.scale, max_side=form.max_side)
    except (ValueError, OverflowError) as e:
        raise ApiError(422, "invalid_input", str(e)) from None
    h, w = plan.padded_size
    if h * w > limit:
        raise ApiError(422, "too_many_pixels", f"the network would run at {w}x{h} = {h * w} pixels, over the "
                       f"limit of {limit} (--max-pixels); pass max_side (e.g. max_side=1280) or a smaller scale")


def _check_rig(name: str, rig: "StereoRig", size: tuple[int, int]) -> None:
    """Refuse images (`size`: H, W) of another size than rig `name` was calibrated at, naming the rig as
    requests do (the rig's own error names its calibration file, a path on this server)."""
    if rig.size is not None and (size[1], size[0]) != tuple(rig.size):
        raise ApiError(422, "invalid_input", f"the images are {size[1]}x{size[0]} (WxH) but rig {name!r} is "
                       f"calibrated for {rig.size[0]}x{rig.size[1]}; send frames at the calibrated resolution "
                       "(GET /v1/models lists each rig's size)")


def _check_decoded(sizes: list[tuple[int, int]], limit: int) -> None:
    """Refuse a request whose images hold more than `limit` pixels together (from their headers):
    decoding, resizing and answering cost time and memory in proportion to them, whatever max_side is."""
    total = sum(h * w for h, w in sizes)
    if total > limit:
        raise ApiError(422, "too_many_pixels", f"the two images hold {total} pixels together, over the limit of "
                       f"{limit} per request (--max-request-pixels); shrink them before uploading")


class _Abandoned(Exception):
    """The request's client has gone or its deadline passed: the job stops at its next stage."""


def _predict(name: str, matcher: StereoMatcher, metrics: Metrics, left: bytes, right: bytes, form: PairForm,
             quantity: Callable[[StereoResult], Quantity], rig: "StereoRig | None",
             abandoned: threading.Event | None = None) -> Rendered:
    """Decode, predict and encode one pair (runs on a pool thread). Once `abandoned` is set (the
    answer went out as 499 / 504) the job stops between stages; the network run itself cannot be
    interrupted."""
    def alive() -> None:
        if abandoned is not None and abandoned.is_set():
            raise _Abandoned

    try:
        alive()
        l_img = decode_image("left", left)
        alive()
        r_img = decode_image("right", right)
        alive()
        result = matcher.predict(l_img, r_img, PredictOptions(scale=form.scale, max_side=form.max_side, bgr=True,
                                                              rig=rig))
        del l_img, r_img
        alive()
        q = quantity(result)
    except MemoryError:
        raise ApiError(503, "out_of_memory", "the server ran out of memory for this pair; retry with a "
                       "smaller max_side") from None
    except ValueError as e:                       # the SDK's input errors (sizes, channels, ranges, rig)
        raise ApiError(422, "invalid_input", str(e)) from None
    metrics.inference.labels(name).observe(result.metadata["latency_ms"]["model"] / 1e3)
    alive()
    return render(name, result, q, form.output, cmap=form.cmap.lower(), colorbar=form.colorbar,
                  confidence=form.confidence)


async def _until_disconnect(request: Request) -> None:
    while (await request.receive())["type"] != "http.disconnect":
        pass


async def _result(request: Request, job: "asyncio.Future[Rendered]", timeout_s: float,
                  abandoned: threading.Event) -> Rendered:
    """The job's result; cancels it (freeing a waiting slot) when the client leaves or the deadline passes,
    and sets `abandoned` so a job already running stops at its next stage."""
    remaining = request.scope["state"][DEADLINE_KEY] - time.monotonic()
    gone = asyncio.ensure_future(_until_disconnect(request))
    try:
        done, _ = await asyncio.wait({job, gone}, timeout=max(remaining, 0.0), return_when=asyncio.FIRST_COMPLETED)
    finally:
        gone.cancel()
    if job in done:
        return job.result()
    abandoned.set()
    job.cancel()
    if gone in done:
        raise ApiError(499, "client_closed", "the client closed the connection")
    raise ApiError(504, "timeout", f"no result within the {timeout_s:g} s request timeout (--timeout); retry "
                   "with a smaller max_side or when the server is less busy")


def create_app(matchers: dict[str, StereoMatcher], settings: ServeSettings | None = None,  # noqa: C901
               rigs: "dict[str, StereoRig] | None" = None) -> FastAPI:
    """The service over `matchers` (name -> loaded matcher; the first is the default model) and,
    for /v1/depth, `rigs` (name -> `litematch_sdk.camera.StereoRig`; the first is the default)."""
    if not matchers:
        raise ValueError("create_app needs at least one model")
    settings = settings or ServeSettings()
    rigs = rigs or {}
    pool = InferencePool(settings.workers, settings.queue)
    metrics = Metrics(pool, ROUTES)
    # read once here: a backend's facts may wait for a running inference (OpenVINO's did), and
    # nothing on the event loop may wait
    catalogue = [describe(name, m) for name, m in matchers.items()]
    served_iters = {d["name"]: d["iters"] for d in catalogue}

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        app.state.draining = False
        yield
        app.state.draining = True
        await asyncio.to_thread(pool.shutdown)       # requests in flight finish first

    app = FastAPI(title="LiteMatch stereo", version=__version__, lifespan=lifespan, docs_url=None,
                  redoc_url=None, openapi_url="/v1/openapi.json",
                  description="Disparity and depth from a stereo pair. Errors are JSON: "
                              '{"error": {"code": ..., "message": ...}}.')
    app.state.draining, app.state.pool, app.state.metrics = False, pool, metrics
    errors.install(app)
    app.add_middleware(GuardMiddleware, settings=settings)
    app.add_middleware(MetricsMiddleware, metrics=metrics)
    app.mount("/static", StaticFiles(directory=str(STATIC)), name="static")

    async def answer(request: Request, form: PairForm, quantity: Callable[[StereoResult], Quantity],
                     rig: "StereoRig | None" = None, rig_name: str = "") -> Response:
        """Check everything that is cheap, then run the pair on the pool under the request's deadline."""
        name, matcher = _pick("model", matchers, form.model, "start it with --model")
        _check_options(name, served_iters[name], form)
        left, right = await form.left.read(), await form.right.read()
        size = image_size("left", left, settings.max_image_pixels)
        _check_decoded([size, image_size("right", right, settings.max_image_pixels)], settings.max_request_pixels)
        if rig is not None:
            _check_rig(rig_name, rig, size)
        _check_pixels(matcher, size, form, settings.max_pixels)
        abandoned = threading.Event()
        try:
            running = pool.submit(partial(_predict, name, matcher, metrics, left, right, form, quantity, rig,
                                          abandoned))
        except QueueFull as e:
            raise ApiError(503, "queue_full", f"all {pool.capacity} inference slots are busy "
                           f"({settings.workers} running, {settings.queue} waiting); retry after "
                           f"{e.retry_after} s", {"Retry-After": str(e.retry_after)}) from None
        out = await _result(request, running, settings.timeout_s, abandoned)
        return Response(out.body, media_type=out.media_type, headers=out.headers)

    @app.get("/", include_in_schema=False)
    async def page() -> HTMLResponse:
        return HTMLResponse((STATIC / "index.html").read_text(encoding="utf-8"), headers=PAGE_HEADERS)

    @app.get("/healthz", summary="Liveness: the process answers")
    async def healthz() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/readyz", summary="Readiness: models loaded and not shutting down",
             responses={503: ERROR_RESPONSES[503]})
    async def readyz() -> JSONResponse:
        if app.state.draining:
            return errors.error_response(503, "draining", "the server is shutting down")
        return JSONResponse({"status": "ready", "models": list(matchers), "rigs": list(rigs), **pool.stats()})

    @app.get("/metrics", summary="Prometheus metrics", response_class=Response)
    async def prometheus() -> Response:
        return Response(metrics.render(), media_type=CONTENT_TYPE)

    @app.get("/v1/models", summary="The models (and camera rigs) this server holds")
    async def models() -> dict[str, object]:
        return {"default": catalogue[0]["name"], "models": catalogue,
                "rigs": [{"name": n, **r.describe(), "source": errors.scrub(r.source)} for n, r in rigs.items()],
                "limits": {"max_body_bytes": settings.max_body_bytes, "max_image_pixels": settings.max_image_pixels,
                           "max_request_pixels": settings.max_request_pixels, "max_pixels": settings.max_pixels,
                           "timeout_s": settings.timeout_s}}

    @app.post("/v1/disparity", summary="Disparity of a rectified pair", response_class=Response,
              responses={200: {"content": {t: {} for t in MEDIA_TYPES.values()},
                               "description": "png: coloured disparity; npy / pfm: float32 disparity in input "
                                              "pixels (inf = invalid); json: summary + base64 PNGs"},
                         **ERROR_RESPONSES})
    async def disparity(request: Request, form: Annotated[PairForm, Depends(pair_form)]) -> Response:
        return await answer(request, form, disparity_of)

    @app.post("/v1/depth", summary="Metric depth of a raw pair from a camera rig loaded at start-up",
              response_class=Response,
              responses={200: {"content": {t: {} for t in MEDIA_TYPES.values()},
                               "description": "png: coloured depth; npy / pfm: float32 depth in the rig's unit "
                                              "(NaN = invalid); json: summary + base64 PNGs"},
                         **ERROR_RESPONSES})
    async def depth(request: Request, form: Annotated[PairForm, Depends(pair_form)],
                    rig: Annotated[str | None,
                                   Form(description="rig name (GET /v1/models); default: the first")] = None,
                    min_depth: Annotated[float | None, Form(gt=0, description="nearer is invalid")] = None,
                    max_depth: Annotated[float | None, Form(gt=0, description="farther is invalid")] = None,
                    ) -> Response:
        rig_name, chosen = _pick("rig", rigs, rig, "start it with --rig CALIBRATION_FILE")
        if min_depth is not None and max_depth is not None and not min_depth < max_depth:
            raise ApiError(422, "invalid_option", f"min_depth {min_depth:g} is not below max_depth {max_depth:g}; "
                           "no depth could be valid")
        return await answer(request, form, partial(depth_of, unit=chosen.unit, min_depth=min_depth,
                                                   max_depth=max_depth), chosen, rig_name)

    return app
