"""Depth maps to coloured point clouds, written as PLY (numpy only).

    points, mask = depth_to_points(result.to_depth(fx, baseline), fx, fx, cx, cy)
    write_ply("cloud.ply", points, left_rgb[mask])

Points are in the left camera's frame, in the depth's unit: x right, y down, z forward
(the pinhole model with pixel centres at integer coordinates: ``x = (u - cx) * z / fx``).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO

import numpy as np

from .io import atomic_write

PathLike = str | os.PathLike
#: One PLY vertex: float32 position and uint8 RGB colour, little-endian.
VERTEX_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                         ("red", "u1"), ("green", "u1"), ("blue", "u1")])
#: Enough significant digits to read every float32 back exactly.
_ASCII_FMT = "%.9g %.9g %.9g %d %d %d"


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
    mask = np.isfinite(z) & (z > 0)
    if max_depth is not None:
        if not max_depth > 0:
            raise ValueError(f"max_depth must be > 0 (in the depth's unit), got {max_depth}")
        mask &= z <= max_depth
    v, u = np.nonzero(mask)
    zm = z[mask].astype(np.float64)
    points = np.stack([(u - cx) * zm / fx, (v - cy) * zm / fy, zm], axis=1)
    return points.astype(np.float32), mask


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
