"""The FastAPI application: routes, the inference call and its deadline.

Serving path: request -> `StereoMatcher` (loaded once at start-up) -> backend -> model/graph.
Everything CPU-heavy (decoding, the network, encoding) runs on the `InferencePool`; the event
loop only checks headers and limits, and reads model facts cached at start-up (never the
matcher's live `info`, which a backend may make wait for a running inference), so a full pool
never blocks health probes, metrics or a 503. `create_app` builds a `Service` and adds each
route group with a builder of its own.
"""
from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from functools import partial
from importlib.resources import files
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import Depends, FastAPI, Form, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles

from .. import __version__
from ..runtime.matcher import StereoMatcher
from ..runtime.options import PredictOptions
from ..runtime.result import StereoResult
from . import errors
from .checks import PairForm, check_decoded, check_options, check_pixels, check_rig, pair_form, pick
from .errors import ApiError
from .guard import DEADLINE_KEY, GuardMiddleware
from .metrics import CONTENT_TYPE, Metrics, MetricsMiddleware
from .models import describe
from .pool import InferencePool, QueueFull
from .render import MEDIA_TYPES, Quantity, Rendered, depth_of, disparity_of, render
from .security import HostCheckMiddleware, SecurityHeadersMiddleware
from .settings import ServeSettings
from .uploads import decode_image, image_size

if TYPE_CHECKING:
    from ..camera import StereoRig

STATIC = files(__package__) / "static"
ROUTES = {"/", "/healthz", "/readyz", "/metrics", "/v1/models", "/v1/disparity", "/v1/depth", "/v1/openapi.json"}
ERROR_RESPONSES = {code: {"description": text, "content": {"application/json": {"example": {
    "error": {"code": name, "message": "what went wrong and how to fix it"}}}}}
    for code, name, text in ((400, "untrusted_host", "the Host header is not one the server answers to"),
                             (401, "unauthorized", "API key missing or wrong"),
                             (413, "body_too_large", "request body over --max-body-mb"),
                             (422, "invalid_image", "bad image, option or size (over --max-pixels ...)"),
                             (503, "queue_full", "every inference slot is busy; see Retry-After"),
                             (504, "timeout", "no result within --timeout"))}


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
                                                              rig=rig, local_search=form.local_search))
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


@dataclass
class Service:
    """What the routes share: the models and rigs, the limits, the pool and the facts read at start-up."""

    matchers: dict[str, StereoMatcher]
    settings: ServeSettings
    rigs: "dict[str, StereoRig]"
    pool: InferencePool = field(init=False)
    metrics: Metrics = field(init=False)
    catalogue: list[dict[str, Any]] = field(init=False)
    served_iters: dict[str, int | None] = field(init=False)

    def __post_init__(self) -> None:
        if not self.matchers:
            raise ValueError("create_app needs at least one model")
        self.pool = InferencePool(self.settings.workers, self.settings.queue)
        self.metrics = Metrics(self.pool, ROUTES)
        # read once here: a backend's facts may wait for a running inference (OpenVINO's did), and
        # nothing on the event loop may wait
        self.catalogue = [describe(name, m) for name, m in self.matchers.items()]
        self.served_iters = {d["name"]: d["iters"] for d in self.catalogue}

    async def answer(self, request: Request, form: PairForm, quantity: Callable[[StereoResult], Quantity],
                     rig: "StereoRig | None" = None, rig_name: str = "") -> Response:
        """Check everything that is cheap, then run the pair on the pool under the request's deadline."""
        s = self.settings
        name, matcher = pick("model", self.matchers, form.model, "start it with --model")
        check_options(name, self.served_iters[name], form)
        left, right = await form.left.read(), await form.right.read()
        size = image_size("left", left, s.max_image_pixels)
        check_decoded([size, image_size("right", right, s.max_image_pixels)], s.max_request_pixels)
        if rig is not None:
            check_rig(rig_name, rig, size)
        check_pixels(matcher, size, form, s.max_pixels)
        abandoned = threading.Event()
        try:
            running = self.pool.submit(partial(_predict, name, matcher, self.metrics, left, right, form, quantity,
                                               rig, abandoned))
        except QueueFull as e:
            raise ApiError(503, "queue_full", f"all {self.pool.capacity} inference slots are busy "
                           f"({s.workers} running, {s.queue} waiting); retry after "
                           f"{e.retry_after} s", {"Retry-After": str(e.retry_after)}) from None
        out = await _result(request, running, s.timeout_s, abandoned)
        return Response(out.body, media_type=out.media_type, headers=out.headers)


def _new_app(service: Service) -> FastAPI:
    """The bare application: its lifespan (drain the pool on shutdown), error handlers and middleware.

    Middleware runs outermost first: the security headers wrap every answer (a refused Host's
    included), the Host check runs before metrics, the key and the body limits."""
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        app.state.draining = False
        yield
        app.state.draining = True
        await asyncio.to_thread(service.pool.shutdown)       # requests in flight finish first

    app = FastAPI(title="LiteMatch stereo", version=__version__, lifespan=lifespan, docs_url=None,
                  redoc_url=None, openapi_url="/v1/openapi.json",
                  description="Disparity and depth from a stereo pair. Errors are JSON: "
                              '{"error": {"code": ..., "message": ...}}.')
    app.state.draining, app.state.pool, app.state.metrics = False, service.pool, service.metrics
    errors.install(app)
    app.add_middleware(GuardMiddleware, settings=service.settings)
    app.add_middleware(MetricsMiddleware, metrics=service.metrics)
    app.add_middleware(HostCheckMiddleware, allowed_hosts=service.settings.hosts)
    app.add_middleware(SecurityHeadersMiddleware)
    app.mount("/static", StaticFiles(directory=str(STATIC)), name="static")
    return app


def _add_probes(app: FastAPI, service: Service) -> None:
    """The page, /healthz, /readyz and /metrics."""
    @app.get("/", include_in_schema=False)
    async def page() -> HTMLResponse:
        return HTMLResponse((STATIC / "index.html").read_text(encoding="utf-8"))

    @app.get("/healthz", summary="Liveness: the process answers")
    async def healthz() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/readyz", summary="Readiness: models loaded and not shutting down",
             responses={503: ERROR_RESPONSES[503]})
    async def readyz() -> JSONResponse:
        if app.state.draining:
            return errors.error_response(503, "draining", "the server is shutting down")
        return JSONResponse({"status": "ready", "models": list(service.matchers), "rigs": list(service.rigs),
                             **service.pool.stats()})

    @app.get("/metrics", summary="Prometheus metrics", response_class=Response)
    async def prometheus() -> Response:
        return Response(service.metrics.render(), media_type=CONTENT_TYPE)


def _add_models(app: FastAPI, service: Service) -> None:
    """GET /v1/models: the models, the rigs and the limits."""
    s = service.settings

    @app.get("/v1/models", summary="The models (and camera rigs) this server holds")
    async def models() -> dict[str, object]:
        return {"default": service.catalogue[0]["name"], "models": service.catalogue,
                "rigs": [{"name": n, **r.describe(), "source": errors.scrub(r.source)}
                         for n, r in service.rigs.items()],
                "limits": {"max_body_bytes": s.max_body_bytes, "max_image_pixels": s.max_image_pixels,
                           "max_request_pixels": s.max_request_pixels, "max_pixels": s.max_pixels,
                           "timeout_s": s.timeout_s}}


def _pair_responses(what: str, unit: str, invalid: str) -> dict[int | str, dict[str, Any]]:
    return {200: {"content": {t: {} for t in MEDIA_TYPES.values()},
                  "description": f"png: coloured {what}; npy / pfm: float32 {what} in {unit} ({invalid} = invalid); "
                                 "json: summary + base64 PNGs"},
            **ERROR_RESPONSES}


def _add_disparity(app: FastAPI, service: Service) -> None:
    """POST /v1/disparity."""
    @app.post("/v1/disparity", summary="Disparity of a rectified pair", response_class=Response,
              responses=_pair_responses("disparity", "input pixels", "inf"))
    async def disparity(request: Request, form: Annotated[PairForm, Depends(pair_form)]) -> Response:
        return await service.answer(request, form, disparity_of)


def _add_depth(app: FastAPI, service: Service) -> None:
    """POST /v1/depth: disparity through a rig loaded at start-up, as metric depth."""
    @app.post("/v1/depth", summary="Metric depth of a raw pair from a camera rig loaded at start-up",
              response_class=Response, responses=_pair_responses("depth", "the rig's unit", "NaN"))
    async def depth(request: Request, form: Annotated[PairForm, Depends(pair_form)],
                    rig: Annotated[str | None,
                                   Form(description="rig name (GET /v1/models); default: the first")] = None,
                    min_depth: Annotated[float | None, Form(gt=0, description="nearer is invalid")] = None,
                    max_depth: Annotated[float | None, Form(gt=0, description="farther is invalid")] = None,
                    ) -> Response:
        rig_name, chosen = pick("rig", service.rigs, rig, "start it with --rig CALIBRATION_FILE")
        if min_depth is not None and max_depth is not None and not min_depth < max_depth:
            raise ApiError(422, "invalid_option", f"min_depth {min_depth:g} is not below max_depth {max_depth:g}; "
                           "no depth could be valid")
        return await service.answer(request, form, partial(depth_of, unit=chosen.unit, min_depth=min_depth,
                                                           max_depth=max_depth), chosen, rig_name)


def create_app(matchers: dict[str, StereoMatcher], settings: ServeSettings | None = None,
               rigs: "dict[str, StereoRig] | None" = None) -> FastAPI:
    """The service over `matchers` (name -> loaded matcher; the first is the default model) and,
    for /v1/depth, `rigs` (name -> `litematch_sdk.camera.StereoRig`; the first is the default)."""
    service = Service(matchers, settings or ServeSettings(), rigs or {})
    app = _new_app(service)
    for add in (_add_probes, _add_models, _add_disparity, _add_depth):
        add(app, service)
    return app
