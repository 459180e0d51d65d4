"""Disparity visualisation: colour maps and side-by-side panels (uint8 RGB)."""
from __future__ import annotations

import cv2
import numpy as np

#: OpenCV colour maps by lower-case name: "turbo", "inferno", "magma", "jet", "viridis", ...
COLORMAPS: dict[str, int] = {
    name.removeprefix("COLORMAP_").lower(): getattr(cv2, name) for name in dir(cv2) if name.startswith("COLORMAP_")
}
#: Percentiles of the valid values that set the default colour range.
ROBUST_PERCENTILES = (1.0, 99.0)


def colorize(
    disp: np.ndarray,
    *,
    cmap: str = "turbo",
    vmin: float | None = None,
    vmax: float | None = None,
    valid: np.ndarray | None = None,
    invalid_color: tuple[int, int, int] = (0, 0, 0),
) -> np.ndarray:
    """Map an HxW disparity to a uint8 HxWx3 RGB image.

    Values are scaled linearly from `vmin` (first colour) to `vmax` (last colour) and
    clipped. Each bound left as None defaults to a robust range: the 1st (vmin) and
    99th (vmax) percentile of the valid finite values, so a few outliers do not wash
    out the map. NaN, inf and pixels False in `valid` are painted `invalid_color`.
    """
    cmap_id = COLORMAPS.get(cmap.lower())
    if cmap_id is None:
        raise ValueError(f"unknown colour map {cmap!r}; choose one of {', '.join(sorted(COLORMAPS))}")
    d = np.asarray(disp, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"colorize needs an HxW disparity map, got shape {d.shape}; squeeze batch/channel axes")
    mask = np.isfinite(d)
    if valid is not None:
        if np.shape(valid) != d.shape:
            raise ValueError(f"valid mask shape {np.shape(valid)} does not match disparity shape {d.shape}")
        mask &= np.asarray(valid, dtype=bool)
    out = np.empty((*d.shape, 3), dtype=np.uint8)
    out[:] = np.asarray(invalid_color, dtype=np.uint8)
    if not mask.any():
        return out
    lo, hi = (vmin, vmax) if vmin is not None and vmax is not None else np.percentile(d[mask], ROBUST_PERCENTILES)
    lo, hi = float(lo if vmin is None else vmin), float(hi if vmax is None else vmax)
    scaled = np.clip((np.where(mask, d, lo) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    rgb = cv2.applyColorMap(np.rint(scaled * 255).astype(np.uint8), cmap_id)[:, :, ::-1]
    out[mask] = rgb[mask]
    return out


def _as_uint8_rgb(img: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{what} must be HxWx3 RGB or HxW grey, got shape {a.shape}")
    return a if a.dtype == np.uint8 else np.clip(np.rint(a), 0, 255).astype(np.uint8)


def side_by_side(left_rgb: np.ndarray, colored: np.ndarray) -> np.ndarray:
    """A uint8 panel: the left image (uint8, or float in 0..255) next to the coloured disparity."""
    left = _as_uint8_rgb(left_rgb, "left image")
    right = _as_uint8_rgb(colored, "coloured disparity")
    if left.shape[0] != right.shape[0]:
        raise ValueError(f"left image height {left.shape[0]} differs from disparity height {right.shape[0]}; "
                         "colourise the disparity at the image's resolution")
    return np.concatenate([left, right], axis=1)
