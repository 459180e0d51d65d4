"""Disparity -> metric depth -> 3-D points -> PLY: the SDK's one place for this geometry.

    depth = disparity_to_depth(disp, focal, baseline, doffs)          # f·B / (d + doffs)
    points, mask = disparity_to_points(disp, Q)                       # as cv2.reprojectImageTo3D
    points, mask = depth_to_points(depth, fx, fy, cx, cy)
    write_ply("cloud.ply", points, left_rgb[mask])

`doffs` is the principal-point offset cx_right - cx_left of a rectified pair (Middlebury's
name); it is 0 for OpenCV's CALIB_ZERO_DISPARITY rectification. Depth is in the baseline's
unit. Points are in the (rectified) left camera's frame: x right, y down, z forward, pixel
centres at integer coordinates (``x = (u - cx) * z / fx``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

from ..io import atomic_write, write_pfm

PathLike = str | os.PathLike
#: One PLY vertex: float32 position and uint8 RGB colour, little-endian.
VERTEX_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                         ("red", "u1"), ("green", "u1"), ("blue", "u1")])
#: Enough significant digits to read every float32 back exactly.
_ASCII_FMT = "%.9g %.9g %.9g %d %d %d"
#: Depth file kinds: float32 in the depth's unit (.npy, .pfm; NaN = invalid) or 16-bit PNG in mm (0 = invalid).
DEPTH_EXTENSIONS = (".npy", ".pfm", ".png")
#: Metres per unit of the lengths a calibration may use.
METRES_PER_UNIT = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}


def _positive(name: str, value: float, what: str) -> None:
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number ({what}), got {value}")


def range_mask(z: np.ndarray, min_depth: float | None = None, max_depth: float | None = None) -> np.ndarray:
    """Where depth `z` is finite, > 0 and inside [min_depth, max_depth] (each bound optional)."""
    mask = np.isfinite(z) & (z > 0)
    for name, bound in (("min_depth", min_depth), ("max_depth", max_depth)):
        if bound is not None:
            if not bound > 0:
                raise ValueError(f"{name} must be > 0 (in the depth's unit), got {bound}")
            mask &= (z >= bound) if name == "min_depth" else (z <= bound)
    return mask


def disparity_to_depth(disparity: np.ndarray, focal: float, baseline: float, doffs: float = 0.0, *,
                       valid: np.ndarray | None = None, min_depth: float | None = None,
                       max_depth: float | None = None) -> np.ndarray:
    """Depth = focal * baseline / (disparity + doffs) as float32 HxW, NaN where not usable.

    `focal` in rectified pixels, `baseline` in the unit wanted for depth, `doffs` in pixels.
    A pixel is NaN where `valid` (if given) is False, d + doffs <= 0, or the depth is outside
    the optional [min_depth, max_depth].
    """
    _positive("focal", focal, "the rectified focal length in pixels")
    _positive("baseline", baseline, "the distance between the cameras")
    if not np.isfinite(doffs):
        raise ValueError(f"doffs must be a finite number of pixels (cx_right - cx_left), got {doffs}")
    d = np.asarray(disparity, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(d + doffs > 0, focal * baseline / (d + doffs), np.nan)
    keep = range_mask(z, min_depth, max_depth)
    if valid is not None:
        keep &= np.asarray(valid, bool)
    return np.where(keep, z, np.nan).astype(np.float32)


def disparity_to_xyz(disparity: np.ndarray, Q: np.ndarray, *, valid: np.ndarray | None = None) -> np.ndarray:
    """HxWx3 float32 points, ``[X Y Z W] = Q @ [x y d 1]``, XYZ/W, as `cv2.reprojectImageTo3D`; NaN where unusable.

    A pixel is NaN where `valid` (if given) is False or W <= 0 (at or beyond infinity).
    """
    d = np.asarray(disparity, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"disparity must be an HxW map, got shape {d.shape}")
    q = np.asarray(Q, dtype=np.float64)
    if q.shape != (4, 4):
        raise ValueError(f"Q must be the 4x4 matrix of cv2.stereoRectify, got shape {q.shape}")
    v, u = np.mgrid[0:d.shape[0], 0:d.shape[1]].astype(np.float64)
    hom = np.stack([u, v, d, np.ones_like(d)], axis=-1) @ q.T
    with np.errstate(divide="ignore", invalid="ignore"):
        xyz = hom[..., :3] / hom[..., 3:]
    keep = np.isfinite(d) & (hom[..., 3] > 0)
    if valid is not None:
        keep &= np.asarray(valid, bool)
    return np.where(keep[..., None], xyz, np.nan).astype(np.float32)


def disparity_to_points(disparity: np.ndarray, Q: np.ndarray, *, valid: np.ndarray | None = None,
                        min_depth: float | None = None,
                        max_depth: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """((N,3) float32 points, HxW mask of the pixels used) by the Q reprojection, with a depth range.

    The points follow the mask's row-major order, so ``image[mask]`` gives their colours.
    """
    xyz = disparity_to_xyz(disparity, Q, valid=valid)
    mask = range_mask(xyz[..., 2], min_depth, max_depth)
    return xyz[mask], mask


def write_depth(path: PathLike, depth: np.ndarray, unit: str = "m") -> Path:
    """Atomically write a depth map (NaN = invalid) by extension; returns the path.

    .npy / .pfm: float32 in the depth's own `unit`. .png: 16-bit unsigned in millimetres
    (round(depth in mm), 0 = invalid or beyond 65.535 m), the convention of most RGB-D tools.
    """
    p = Path(path)
    ext = p.suffix.lower()
    z = np.asarray(depth, dtype=np.float32)
    if z.ndim != 2:
        raise ValueError(f"depth must be an HxW map, got shape {z.shape}")
    if ext == ".pfm":
        return write_pfm(p, z)
    if ext == ".npy":
        return atomic_write(p, lambda tmp: np.save(tmp, z))
    if ext == ".png":
        if unit not in METRES_PER_UNIT:
            raise ValueError(f"unknown depth unit {unit!r}; use one of {', '.join(METRES_PER_UNIT)}")
        mm = z.astype(np.float64) * (METRES_PER_UNIT[unit] * 1e3)
        ok = np.isfinite(mm) & (mm > 0) & (np.rint(mm) <= 65535)
        png = np.where(ok, np.rint(np.where(ok, mm, 0)), 0).astype(np.uint16)

        def write(tmp: Path) -> None:
            if not cv2.imwrite(str(tmp), png):
                raise OSError(f"OpenCV could not write {p}")

        return atomic_write(p, write)
    raise ValueError(f"{p}: unsupported depth extension {p.suffix or '(none)'!r}; use one of "
                     f"{', '.join(DEPTH_EXTENSIONS)}")


def depth_to_points(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, *,
                    max_depth: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Back-project an HxW depth map: ((N,3) float32 points, HxW bool mask of the pixels used).

    A pixel is used where its depth is finite, > 0 and (if given) <= `max_depth`; the points
    follow the mask's row-major order, so ``image[mask]`` gives their colours.
    """
    z = np.asarray(depth, dtype=np.float32)
    if z.ndim != 2:
        raise ValueError(f"depth must be an HxW map, got shape {z.shape}; squeeze batch/channel axes first")
    for name, f in (("fx", fx), ("fy", fy)):
        if not (np.isfinite(f) and f > 0):
            raise ValueError(f"{name} must be a positive focal length in pixels, got {f}")
    mask = range_mask(z, max_depth=max_depth)
    v, u = np.nonzero(mask)
    zm = z[mask].astype(np.float64)
    points = np.stack([(u - cx) * zm / fx, (v - cy) * zm / fy, zm], axis=1)
    return points.astype(np.float32), mask


@dataclass(frozen=True, eq=False)
class PointCloud:
    """(N,3) float32 `points`, (N,3) uint8 RGB `colors`, and the HxW `mask` of the pixels they came from."""

    points: np.ndarray
    colors: np.ndarray
    mask: np.ndarray

    def save(self, path: PathLike, binary: bool = True) -> Path:
        """Write the cloud as PLY (see `write_ply`); returns the path."""
        return write_ply(path, self.points, self.colors, binary=binary)


def _vertices(points: np.ndarray, colors: np.ndarray) -> np.ndarray:
    p, c = np.asarray(points), np.asarray(colors)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be an (N, 3) array, got shape {p.shape}")
    if c.shape != p.shape or c.dtype != np.uint8:
        raise ValueError(f"colors must be a uint8 (N, 3) array matching points {p.shape}, got {c.dtype.name} "
                         f"{c.shape}; index the uint8 RGB image with the mask of depth_to_points")
    bad = int((~np.isfinite(p)).any(axis=1).sum())
    if bad:
        raise ValueError(f"{bad} points have NaN/inf coordinates; drop them first (depth_to_points does)")
    v = np.empty(len(p), dtype=VERTEX_DTYPE)
    for i, axis in enumerate("xyz"):
        v[axis] = p[:, i]
    for i, channel in enumerate(("red", "green", "blue")):
        v[channel] = c[:, i]
    return v


def _header(count: int, binary: bool) -> bytes:
    fmt = "binary_little_endian" if binary else "ascii"
    props = "".join(f"property {'float' if VERTEX_DTYPE[n].kind == 'f' else 'uchar'} {n}\n"
                    for n in VERTEX_DTYPE.names)
    return (f"ply\nformat {fmt} 1.0\ncomment written by litematch-sdk\n"
            f"element vertex {count}\n{props}end_header\n").encode("ascii")


def write_ply(path: PathLike, points: np.ndarray, colors: np.ndarray, binary: bool = True) -> Path:
    """Atomically write a coloured point cloud as PLY (binary little-endian, or ASCII); returns the path.

    `points` is (N,3) float (stored as float32), `colors` (N,3) uint8 RGB.
    """
    v = _vertices(points, colors)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            f.write(_header(len(v), binary))
            _write_body(f, v, binary)

    return atomic_write(path, write)


def _write_body(f: BinaryIO, v: np.ndarray, binary: bool) -> None:
    if binary:
        f.write(v.tobytes())
    elif len(v):
        rows = np.column_stack([v[n].astype(np.float64) for n in VERTEX_DTYPE.names])
        np.savetxt(f, rows, fmt=_ASCII_FMT)
