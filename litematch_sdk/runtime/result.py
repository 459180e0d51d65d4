"""`StereoResult`: one prediction at the input resolution, with its pictures, geometry and files.

    result = matcher.predict("left.png", "right.png")
    result.save("disparity.png")                          # coloured; .pfm / .npy write the raw values
    depth = result.to_depth(fx=721.5, baseline=0.54)      # or result.to_points(rig).save("cloud.ply")
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..geometry.pointcloud import PointCloud, disparity_to_depth, disparity_to_points
from ..io import load_image, save_image, write_disparity
from .viz import ColorRange, DepthScale, Style, apply_range, color_range, depth_ticks, panel, png_text, with_colorbar

if TYPE_CHECKING:
    from ..camera import Rectification, StereoRig

PathLike = str | os.PathLike
ImageSource = Any            # a path, a numpy array or a PIL image: see litematch_sdk.io.load_image
SAVE_KINDS = ("color", "raw", "confidence")
RAW_SUFFIXES = (".pfm", ".npy")
#: The confidence colouring of `StereoResult.panel`.
CONFIDENCE_RANGE = ColorRange(0.0, 1.0, "viridis", "", "confidence")


@dataclass(frozen=True, eq=False)            # arrays: compare fields with numpy, not ==
class StereoResult:
    """One prediction at the input resolution.

    `disparity` is float32 HxW in positive input pixels (x_right = x_left - d), `confidence`
    float32 HxW in [0, 1], `valid` where the disparity is finite and > 0 and passed the
    filters asked for (`litematch_sdk.runtime.validity`), and `metadata` records the backend, model,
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
        """The disparity as uint8 HxWx3 RGB; invalid pixels are black (see `litematch_sdk.runtime.viz.colorize`).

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
        the baseline's unit (the rig's `unit`). See `litematch_sdk.geometry.pointcloud.disparity_to_depth`.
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
