"""What a pair request sends (`PairForm`) and the checks that cost nothing: the served model or
rig by name, options the model can honour, and pixel counts read from the image headers."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Literal

from fastapi import File, Form, UploadFile

from ..runtime.matcher import StereoMatcher
from ..runtime.viz import COLORMAPS
from .errors import ApiError

if TYPE_CHECKING:
    from ..camera import StereoRig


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
    local_search: bool = False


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
    local_search: Annotated[bool, Form(description="refine at full resolution by the census local search")] = False,
) -> PairForm:
    return PairForm(left, right, model, iters, scale, max_side, output, cmap, colorbar, confidence, local_search)


#: The most characters of a client's value an error message repeats.
ECHO_CHARS = 64


def echo(value: str) -> str:
    """`value` for an error message: its repr, cut to ECHO_CHARS (a 900 KB field is not sent back whole)."""
    return repr(value) if len(value) <= ECHO_CHARS else f"{value[:ECHO_CHARS]!r}... ({len(value)} characters)"


def pick(kind: str, served: dict[str, Any], name: str | None, hint: str) -> tuple[str, Any]:
    """The served `kind` ("model", "rig") called `name`, or the first when None."""
    if not served:
        raise ApiError(422, f"no_{kind}", f"this server holds no {kind}; {hint}")
    name = name or next(iter(served))
    if name not in served:
        raise ApiError(422, f"unknown_{kind}", f"{kind} {echo(name)} is not served here; choose one of "
                       f"{', '.join(served)} (GET /v1/models)")
    return name, served[name]


def check_options(name: str, served: int | None, form: PairForm) -> None:
    """Refuse options the served model (`served`: its iteration count) cannot honour."""
    if form.iters is not None and served is None:
        raise ApiError(422, "invalid_option", f"model {name!r} has no iterations (iters is for the ir variant)")
    if form.iters is not None and form.iters != served:
        raise ApiError(422, "invalid_option", f"model {name!r} is served with iters={served}; the count is "
                       "fixed when the server starts (litematch serve --iters N)")
    if form.scale is not None and form.max_side is not None:
        raise ApiError(422, "invalid_option", "give either scale or max_side, not both")
    if form.cmap.lower() not in COLORMAPS:
        raise ApiError(422, "invalid_option", f"unknown colour map {echo(form.cmap)}; choose one of "
                       f"{', '.join(sorted(COLORMAPS))}")
    if form.confidence and form.output != "json":
        raise ApiError(422, "invalid_option", f"confidence=true needs output=json; the {form.output} body holds "
                       "one map only")


def check_pixels(matcher: StereoMatcher, size: tuple[int, int], form: PairForm, limit: int) -> None:
    try:
        plan = matcher.plan(size, scale=form.scale, max_side=form.max_side)
    except (ValueError, OverflowError) as e:
        raise ApiError(422, "invalid_input", str(e)) from None
    h, w = plan.padded_size
    if h * w > limit:
        raise ApiError(422, "too_many_pixels", f"the network would run at {w}x{h} = {h * w} pixels, over the "
                       f"limit of {limit} (--max-pixels); pass max_side (e.g. max_side=1280) or a smaller scale")


def check_rig(name: str, rig: "StereoRig", size: tuple[int, int]) -> None:
    """Refuse images (`size`: H, W) of another size than rig `name` was calibrated at, naming the rig as
    requests do (the rig's own error names its calibration file, a path on this server)."""
    if rig.size is not None and (size[1], size[0]) != tuple(rig.size):
        raise ApiError(422, "invalid_input", f"the images are {size[1]}x{size[0]} (WxH) but rig {name!r} is "
                       f"calibrated for {rig.size[0]}x{rig.size[1]}; send frames at the calibrated resolution "
                       "(GET /v1/models lists each rig's size)")


def check_decoded(sizes: list[tuple[int, int]], limit: int) -> None:
    """Refuse a request whose images hold more than `limit` pixels together (from their headers):
    decoding, resizing and answering cost time and memory in proportion to them, whatever max_side is."""
    total = sum(h * w for h, w in sizes)
    if total > limit:
        raise ApiError(422, "too_many_pixels", f"the two images hold {total} pixels together, over the limit of "
                       f"{limit} per request (--max-request-pixels); shrink them before uploading")
