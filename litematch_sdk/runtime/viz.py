"""Disparity visualisation (uint8 RGB): colour maps, labelled colour bars and report panels.

`color_range` decides the values a colour map spans (robust percentiles unless fixed) and
returns it as a `ColorRange`, which `StereoResult.colorize` records in its metadata and
`png_text` turns into a PNG text chunk, so a picture says what its colours mean.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from ..geometry.pointcloud import METRES_PER_UNIT, disparity_to_depth

#: OpenCV colour maps by lower-case name: "turbo", "inferno", "magma", "jet", "viridis", ...
COLORMAPS: dict[str, int] = {
    name.removeprefix("COLORMAP_").lower(): getattr(cv2, name) for name in dir(cv2) if name.startswith("COLORMAP_")
}
#: Percentiles of the valid values that set the default colour range.
ROBUST_PERCENTILES = (1.0, 99.0)
#: PNG text-chunk keyword under which a picture records its colour range (JSON).
PNG_TEXT_KEY = "litematch:color_range"
BLACK = (0, 0, 0)
_FONT = cv2.FONT_HERSHEY_SIMPLEX

Tick = tuple[float, str]         # (value in the range's units of colour, label)


@dataclass(frozen=True)
class ColorRange:
    """The values a colour map spans: `vmin` gets its first colour, `vmax` its last.

    `unit` and `quantity` say what the values are ("px" of "disparity", "m" of "depth").
    `vmin` > `vmax` runs the colour map backwards (depth: near values get the last colour).
    """

    vmin: float
    vmax: float
    cmap: str = "turbo"
    unit: str = "px"
    quantity: str = "disparity"

    def as_dict(self) -> dict[str, float | str]:
        return asdict(self)


def _cmap_id(cmap: str) -> int:
    cmap_id = COLORMAPS.get(cmap.lower())
    if cmap_id is None:
        raise ValueError(f"unknown colour map {cmap!r}; choose one of {', '.join(sorted(COLORMAPS))}")
    return cmap_id


def _mask(values: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    mask = np.isfinite(values)
    if valid is not None:
        if np.shape(valid) != values.shape:
            raise ValueError(f"valid mask shape {np.shape(valid)} does not match disparity shape {values.shape}")
        mask &= np.asarray(valid, dtype=bool)
    return mask


def color_range(values: np.ndarray, valid: np.ndarray | None = None, *, vmin: float | None = None,
                vmax: float | None = None, cmap: str = "turbo", unit: str = "px",
                quantity: str = "disparity") -> ColorRange:
    """The colour range for `values` (any shape): each bound left None is the 1st (vmin) or
    99th (vmax) percentile of the finite values that are True in `valid`, so a few outliers
    do not wash out the map; (0, 1) when no value is valid. Pool several frames' values to
    give a clip one range."""
    _cmap_id(cmap)
    for name, v in (("vmin", vmin), ("vmax", vmax)):
        if v is not None and not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v}")
    if vmin is not None and vmax is not None and vmin == vmax:
        raise ValueError(f"vmin and vmax are both {vmin}; give two different values (vmin < vmax)")
    v = np.asarray(values, dtype=np.float32)
    mask = _mask(v, valid)
    lo, hi = np.percentile(v[mask], ROBUST_PERCENTILES) if mask.any() else (0.0, 1.0)
    return ColorRange(float(lo if vmin is None else vmin), float(hi if vmax is None else vmax), cmap, unit, quantity)


def _levels(values: np.ndarray, rng: ColorRange) -> np.ndarray:
    """0..255 colour-map levels of `values` under `rng` (clipped)."""
    span = rng.vmax - rng.vmin
    scaled = (values - rng.vmin) / (span if abs(span) > 1e-12 else 1e-12)
    return np.rint(np.clip(scaled, 0.0, 1.0) * 255).astype(np.uint8)


def apply_range(values: np.ndarray, rng: ColorRange, valid: np.ndarray | None = None,
                invalid_color: tuple[int, int, int] = BLACK) -> np.ndarray:
    """Colour an HxW map with the colour range `rng`; NaN, inf and pixels False in `valid` get `invalid_color`."""
    cmap_id = _cmap_id(rng.cmap)
    d = np.asarray(values, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"colorize needs an HxW disparity map, got shape {d.shape}; squeeze batch/channel axes")
    mask = _mask(d, valid)
    out = np.empty((*d.shape, 3), dtype=np.uint8)
    out[:] = np.asarray(invalid_color, dtype=np.uint8)
    rgb = cv2.applyColorMap(_levels(np.where(mask, d, rng.vmin), rng), cmap_id)[:, :, ::-1]
    out[mask] = rgb[mask]
    return out


def colorize(
    disp: np.ndarray,
    *,
    cmap: str = "turbo",
    vmin: float | None = None,
    vmax: float | None = None,
    valid: np.ndarray | None = None,
    invalid_color: tuple[int, int, int] = BLACK,
) -> np.ndarray:
    """Map an HxW disparity to a uint8 HxWx3 RGB image.

    Values are scaled linearly from `vmin` (first colour) to `vmax` (last colour) and
    clipped; each bound left None follows `color_range` (robust percentiles). NaN, inf and
    pixels False in `valid` are painted `invalid_color`.
    """
    d = np.asarray(disp, dtype=np.float32)
    return apply_range(d, color_range(d, valid, vmin=vmin, vmax=vmax, cmap=cmap), valid, invalid_color)


def png_text(color_range: Mapping[str, Any]) -> dict[str, str]:
    """The PNG text chunk recording a colour range (`ColorRange.as_dict`, as in a result's
    ``metadata["color_range"]``); read it back with ``json.loads(Image.open(p).text[PNG_TEXT_KEY])``."""
    return {PNG_TEXT_KEY: json.dumps(dict(color_range))}


# --------------------------------------------------------------------------- colour bars and panels

def font_scale(height: int) -> float:
    """Text size for a picture `height` pixels tall: readable from 64 px to 2000 px."""
    return float(np.clip(height / 520, 0.33, 1.2))


def _text_size(text: str, scale: float) -> tuple[int, int]:
    (w, h), _ = cv2.getTextSize(text, _FONT, scale, 1)
    return w, h


def _put(img: np.ndarray, text: str, x: int, y: int, scale: float) -> None:
    """Black text whose baseline starts at (x, y)."""
    cv2.putText(img, text, (x, y), _FONT, scale, BLACK, 1, cv2.LINE_AA)


def nice_ticks(lo: float, hi: float, count: int) -> list[float]:
    """Round values (steps of 1, 2 or 5 times a power of ten) in [lo, hi], at most `count` (>= 2)
    of them; the two ends themselves when no two round values fit."""
    lo, hi = min(lo, hi), max(lo, hi)
    if not hi > lo:
        return [lo]
    count = max(2, count)
    raw = (hi - lo) / (count - 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw * (1 - 1e-9))
    first, last = math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9)
    values = [round(k * step, 12) for k in range(first, last + 1)]
    return values if len(values) >= 2 else [lo, hi]


def format_tick(value: float, step: float) -> str:
    """`value` with as many decimals as ticks `step` apart need."""
    decimals = max(0, -math.floor(math.log10(step) + 1e-9)) if step > 0 else 2
    return f"{value:.{decimals}f}"


def default_ticks(rng: ColorRange, count: int) -> list[Tick]:
    """Round values of `rng` labelled with the decimals their spacing needs."""
    values = nice_ticks(rng.vmin, rng.vmax, count)
    step = min(np.diff(values), default=0.0) or abs(values[0]) or 1.0
    return [(v, format_tick(v, step)) for v in values]


def colorbar(rng: ColorRange, height: int, ticks: Sequence[Tick] | None = None, title: str | None = None) -> np.ndarray:
    """A uint8 RGB colour bar `height` pixels tall on white: `rng.vmax` at the top, `rng.vmin`
    at the bottom, labelled `ticks` (value, text) — round values of the range by default —
    under a `title` (the unit by default)."""
    fs = font_scale(height)
    th = _text_size("0", fs)[1]
    top, bottom = 2 * th + 4, th // 2 + 2
    bar_h = height - top - bottom
    if bar_h < 8:
        raise ValueError(f"a colour bar needs a picture at least {top + bottom + 8} px tall, got {height}")
    if ticks is None:
        ticks = default_ticks(rng, int(bar_h // (2.2 * th)) + 1)
    bar_w, gap = max(10, height // 24), 4
    labels = [(v, t) for v, t in ticks if min(rng.vmin, rng.vmax) - 1e-9 <= v <= max(rng.vmin, rng.vmax) + 1e-9]
    title = rng.unit if title is None else title
    width = gap + bar_w + 5 + max([_text_size(t, fs)[0] for _, t in labels] + [_text_size(title, fs)[0] - bar_w]) + gap
    out = np.full((height, width, 3), 255, np.uint8)
    column = np.linspace(rng.vmax, rng.vmin, bar_h, dtype=np.float32)[:, None]
    out[top:top + bar_h, gap:gap + bar_w] = apply_range(np.repeat(column, bar_w, axis=1), rng)
    cv2.rectangle(out, (gap - 1, top - 1), (gap + bar_w, top + bar_h), BLACK, 1)
    _put(out, title, gap, th + 2, fs)
    span = rng.vmax - rng.vmin
    last = -height
    for y, text in sorted((top + int(round((rng.vmax - v) / span * (bar_h - 1))), t) for v, t in labels):
        if y - last < 1.4 * th:                   # too close to the label above: leave it out
            continue
        last = y
        cv2.line(out, (gap + bar_w, y), (gap + bar_w + 3, y), BLACK, 1)
        _put(out, text, gap + bar_w + 5, min(height - 2, y + th // 2), fs)
    return out


def with_colorbar(img: np.ndarray, rng: ColorRange, ticks: Sequence[Tick] | None = None,
                  title: str | None = None) -> np.ndarray:
    """`img` with its colour bar (see `colorbar`) to the right."""
    return np.concatenate([_as_uint8_rgb(img, "coloured image"), colorbar(rng, img.shape[0], ticks, title)], axis=1)


def _as_uint8_rgb(img: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{what} must be HxWx3 RGB or HxW grey, got shape {a.shape}")
    return a if a.dtype == np.uint8 else np.clip(np.rint(a), 0, 255).astype(np.uint8)


def panel(tiles: Sequence[tuple[str, np.ndarray]], columns: int) -> np.ndarray:
    """A report figure: each (title, uint8 RGB image) under its title, on white, `columns` per row
    (each column as wide as its widest tile)."""
    if not tiles:
        raise ValueError("a panel needs at least one tile")
    images = [_as_uint8_rgb(img, f"panel tile {title!r}") for title, img in tiles]
    height = max(i.shape[0] for i in images)
    widths = [max(i.shape[1] for i in images[c::columns]) for c in range(min(columns, len(images)))]
    fs = font_scale(height)
    strip, gap = _text_size("Ag", fs)[1] * 2 + 4, 8
    rows = -(-len(images) // columns)
    out = np.full((rows * (strip + height + gap) - gap, sum(widths) + gap * (len(widths) - 1), 3), 255, np.uint8)
    for k, ((title, _), img) in enumerate(zip(tiles, images)):
        y, x = (k // columns) * (strip + height + gap), sum(widths[:k % columns]) + gap * (k % columns)
        out[y + strip:y + strip + img.shape[0], x:x + img.shape[1]] = img
        _put(out, title, x + 2, y + strip - strip // 3, fs)
    return out


@dataclass(frozen=True)
class DepthScale:
    """What turns disparity into metric depth, for a bar and a tile in metres: ``focal * baseline /
    (d + doffs)`` with `focal` and `doffs` (cx_right - cx_left) in pixels and `baseline` in `unit`
    ("m", "cm" or "mm"). The conversion is `litematch_sdk.geometry.pointcloud.disparity_to_depth`'s."""

    focal: float
    baseline: float
    doffs: float = 0.0
    unit: str = "m"

    def __post_init__(self) -> None:
        if self.unit not in METRES_PER_UNIT:
            raise ValueError(f"unknown length unit {self.unit!r}; use one of {', '.join(METRES_PER_UNIT)}")

    @classmethod
    def of(cls, geometry: Any) -> "DepthScale":
        """The scale of a rectified geometry (`litematch_sdk.camera.Rectification`, in its rig's unit)."""
        return cls(geometry.focal, geometry.baseline, geometry.doffs, geometry.unit)

    def metres(self, disparity: np.ndarray, valid: np.ndarray | None = None, *, min_depth: float | None = None,
               max_depth: float | None = None) -> np.ndarray:
        """Depth in metres (float32, NaN where invalid, d + doffs <= 0 or outside [`min_depth`,
        `max_depth`], given in `unit` as ``--min-depth/--max-depth`` are). The range is decided on
        the depth in `unit`, exactly as `StereoResult.to_depth` decides it for the depth file and
        the point cloud, so the panel drops the same pixels they do."""
        depth = disparity_to_depth(disparity, self.focal, self.baseline * METRES_PER_UNIT[self.unit], self.doffs,
                                   valid=valid)
        if min_depth is None and max_depth is None:
            return depth
        kept = disparity_to_depth(disparity, self.focal, self.baseline, self.doffs, valid=valid,
                                  min_depth=min_depth, max_depth=max_depth)
        return np.where(np.isfinite(kept), depth, np.nan).astype(np.float32)


def depth_ticks(rng: ColorRange, scale: DepthScale, count: int = 7) -> list[Tick]:
    """Ticks for a disparity bar labelled in metres: the depths (2 significant digits) of `count`
    evenly spaced disparities of `rng`, each placed at the disparity of its rounded depth."""
    lo, hi = sorted((rng.vmin, rng.vmax))
    column = np.linspace(hi, max(lo, hi / 50, 1e-6), 512, dtype=np.float32)          # decreasing disparity
    depth = scale.metres(column[None, :])[0]                                           # increasing depth
    known = np.isfinite(depth)
    if known.sum() < 2:
        raise ValueError(f"no depth in metres for disparities {lo:g}..{hi:g} px with doffs {scale.doffs:g} px")
    column, depth = column[known], depth[known]
    ticks: dict[str, float] = {}
    for z in scale.metres(np.linspace(column[0], column[-1], count)[None, :])[0]:
        z = round(float(z), 1 - math.floor(math.log10(z)))
        if depth[0] <= z <= depth[-1]:                            # a rounded depth beyond the bar's ends: no tick
            ticks.setdefault(f"{z:g}", float(np.interp(z, depth, column)))
    return [(pos, label) for label, pos in ticks.items()]


@dataclass(frozen=True)
class Style:
    """How `StereoResult.render` draws a result: colour map and range (None: robust percentiles),
    a colour bar, the report panel, and fx (px) and baseline (m) to label in metres. A result
    predicted with a rig labels in metres from the rig (`DepthScale.of` its rectification) without them."""

    cmap: str = "turbo"
    vmin: float | None = None
    vmax: float | None = None
    colorbar: bool = False
    panel: bool = False
    fx: float | None = None
    baseline: float | None = None
