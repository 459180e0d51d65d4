"""`StereoRig`: a calibrated stereo camera, and its rectified geometry.

OpenCV's conventions throughout: K is the 3x3 intrinsic matrix in pixels, D the distortion
coefficients (k1, k2, p1, p2[, k3[, ...]]), and (R, T) map a point from camera 1's frame to
camera 2's, ``X2 = R @ X1 + T``. Camera 1 is the left camera: for a horizontal rig T ≈ (-B, 0, 0)
with the baseline B in the rig's `unit`. Sizes are OpenCV's (width, height).
"""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import cv2
import numpy as np

from ..geometry.pointcloud import METRES_PER_UNIT

PathLike = str | os.PathLike
#: Distortion-vector lengths OpenCV's pinhole model takes (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [tx ty]]]]).
DISTORTION_LENGTHS = (0, 4, 5, 8, 12, 14)
#: How far R Rᵀ may be from I for a stored rotation: files round to a few decimals (4 decimals of a
#: 1.5° rotation leave it ~1e-4 off), while a scaled or sheared matrix (5·I) is far off.
ROTATION_TOLERANCE = 1e-3
#: The shortest baseline taken for a camera (1 µm): below it depth is noise, and 1e-300 underflows to 0.
MIN_BASELINE_M = 1e-6


#: The calibration-file reader, `litematch_sdk.camera.formats.read_rig`: it registers itself when it loads
#: (importing litematch_sdk.camera loads it), so the file formats depend on the rig and not the way back.
READERS: list[Any] = []


class CalibrationError(ValueError):
    """A calibration that is missing, unreadable or geometrically impossible."""


def _matrix(name: str, value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.size != int(np.prod(shape)):
        raise CalibrationError(f"{where}: {name} must have {int(np.prod(shape))} values ({'x'.join(map(str, shape))}), "
                               f"got shape {a.shape}")
    a = a.reshape(shape)
    if not np.isfinite(a).all():
        raise CalibrationError(f"{where}: {name} has NaN or infinite values")
    return a


def _camera_matrix(name: str, value: Any, where: str, last_row: tuple[int, ...], layout: str, kind: str) -> np.ndarray:
    """A finite 3xN camera matrix with positive focal lengths and the given last row, or a CalibrationError."""
    m = _matrix(name, value, (3, len(last_row)), where)
    if not (m[0, 0] > 0 and m[1, 1] > 0):
        raise CalibrationError(f"{where}: {name} has focal lengths fx={m[0, 0]:g}, fy={m[1, 1]:g}; both must be "
                               f"positive pixels ({layout})")
    if not np.allclose(m[2], last_row):
        raise CalibrationError(f"{where}: {name}'s last row is {m[2].tolist()}, not {list(last_row)}; it is not {kind}")
    return m


def _intrinsics(name: str, value: Any, where: str) -> np.ndarray:
    return _camera_matrix(name, value, where, (0, 0, 1), "check the matrix layout [fx 0 cx; 0 fy cy; 0 0 1]",
                          "an intrinsic matrix (transposed or a projection matrix?)")


def _rotation(name: str, value: Any, where: str) -> np.ndarray:
    r = _matrix(name, value, (3, 3), where)
    off = float(np.abs(r @ r.T - np.eye(3)).max())
    if not (off <= ROTATION_TOLERANCE and np.linalg.det(r) > 0):
        raise CalibrationError(f"{where}: {name} is not a rotation matrix (R Rᵀ is {off:.2g} off I, over "
                               f"{ROTATION_TOLERANCE:g}, or det(R) ≤ 0): {r.tolist()}")
    return r


def _projection(name: str, value: Any, where: str) -> np.ndarray:
    return _camera_matrix(name, value, where, (0, 0, 1, 0), "a projection matrix is [fx 0 cx Tx; 0 fy cy 0; 0 0 1 0]",
                          "a rectified projection matrix")


def check_rectification(saved: dict[str, Any], where: str) -> dict[str, np.ndarray]:
    """R1, R2 (rotations) and P1, P2 (projections) as float arrays, or a `CalibrationError` naming `where`."""
    missing = [k for k in ("R1", "R2", "P1", "P2") if k not in saved]
    if missing:
        raise CalibrationError(f"{where}: the saved rectification lacks {', '.join(missing)}")
    return {"R1": _rotation("R1", saved["R1"], where), "R2": _rotation("R2", saved["R2"], where),
            "P1": _projection("P1", saved["P1"], where), "P2": _projection("P2", saved["P2"], where)}


def _distortion(name: str, value: Any, where: str) -> np.ndarray:
    d = np.asarray([] if value is None else value, dtype=np.float64).ravel()
    if d.size not in DISTORTION_LENGTHS:
        raise CalibrationError(f"{where}: {name} has {d.size} coefficients; OpenCV's pinhole model takes "
                               f"{', '.join(map(str, DISTORTION_LENGTHS))} (fisheye models are not supported)")
    if not np.isfinite(d).all():
        raise CalibrationError(f"{where}: {name} has NaN or infinite values")
    return d


def _cv_dist(d: np.ndarray) -> np.ndarray:
    """OpenCV's form of a distortion vector: 1xN, five zeros for none."""
    return (d if d.size else np.zeros(5)).reshape(1, -1)


@dataclass(frozen=True, eq=False)
class Rectification:
    """The rectified geometry of a rig at one image size (what `cv2.stereoRectify` returns).

    In the rectified pair rows are epipolar lines, the left camera projects with P1 and the
    right with P2; a left pixel (x, y) with disparity d is at depth ``focal * baseline / (d + doffs)``
    and Q maps (x, y, d, 1) to homogeneous 3-D (`cv2.reprojectImageTo3D`).
    """

    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    size: tuple[int, int]                       # (width, height) of the rectified images
    K1: np.ndarray | None = None                # the raw cameras, for the maps; None: already rectified
    D1: np.ndarray | None = None
    K2: np.ndarray | None = None
    D2: np.ndarray | None = None
    unit: str = "m"                             # the baseline's (the rig's) length unit

    def __post_init__(self) -> None:
        checked = check_rectification({"R1": self.R1, "R2": self.R2, "P1": self.P1, "P2": self.P2}, "rectification")
        for k, v in checked.items():
            object.__setattr__(self, k, v)
        if abs(self.P2[1, 3]) > 1e-9 * max(1.0, abs(self.P2[0, 3])) or not self.P2[0, 3] < 0:
            raise CalibrationError(f"P2 = {self.P2.tolist()} is not a horizontal left-right rectification "
                                   "(need P2[0,3] = -focal * baseline < 0, P2[1,3] = 0)")

    @property
    def focal(self) -> float:
        """Rectified focal length in pixels (fx of P1)."""
        return float(self.P1[0, 0])

    @property
    def cx(self) -> float:
        return float(self.P1[0, 2])

    @property
    def cy(self) -> float:
        return float(self.P1[1, 2])

    @property
    def baseline(self) -> float:
        """Distance between the rectified optical centres, in the rig's unit."""
        return float(-self.P2[0, 3] / self.P2[0, 0])

    @property
    def doffs(self) -> float:
        """cx_right - cx_left in pixels (Middlebury's ``doffs``); 0 under CALIB_ZERO_DISPARITY."""
        return float(self.P2[0, 2] - self.P1[0, 2])

    @cached_property
    def Q(self) -> np.ndarray:
        """The 4x4 disparity-to-depth matrix of `cv2.stereoRectify` (horizontal case)."""
        f, b = self.focal, self.baseline
        return np.array([[1, 0, 0, -self.cx], [0, 1, 0, -self.cy], [0, 0, 0, f],
                         [0, 0, 1 / b, self.doffs / b]], dtype=np.float64)

    @property
    def needs_remap(self) -> bool:
        return self.K1 is not None

    @cached_property
    def maps(self) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """((map1x, map1y), (map2x, map2y)) for `cv2.remap`, computed once."""
        if not self.needs_remap:
            raise CalibrationError("this rig is already rectified: it has no rectification maps")
        return tuple(cv2.initUndistortRectifyMap(k, _cv_dist(d), r, p, self.size, cv2.CV_32FC1)      # type: ignore[return-value]
                     for k, d, r, p in ((self.K1, self.D1, self.R1, self.P1), (self.K2, self.D2, self.R2, self.P2)))

    def unrectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The raw, distorted views a rectified pair came from (the inverse of `remap`, for making test data).

        Each raw pixel samples the rectified image where `cv2.undistortPoints` puts it.
        """
        if not self.needs_remap:
            return left, right
        w, h = self.size
        xs, ys = np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)
        grid = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        out = []
        for img, k, d, r, p in ((left, self.K1, self.D1, self.R1, self.P1),
                                (right, self.K2, self.D2, self.R2, self.P2)):
            rect = cv2.undistortPoints(grid, k, _cv_dist(d), R=r, P=p, criteria=criteria).reshape(h, w, 2)
            out.append(cv2.remap(img, rect[..., 0].astype(np.float32), rect[..., 1].astype(np.float32),
                                 cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT))
        return out[0], out[1]

    def remap(self, left: np.ndarray, right: np.ndarray,
              interpolation: int = cv2.INTER_LINEAR) -> tuple[np.ndarray, np.ndarray]:
        """Undistort and rectify a raw pair (numpy images of `size`); returns the inputs if already rectified."""
        if not self.needs_remap:
            return left, right
        return tuple(cv2.remap(img, mx, my, interpolation, borderMode=cv2.BORDER_CONSTANT)    # type: ignore[return-value]
                     for img, (mx, my) in zip((left, right), self.maps))


@dataclass(frozen=True, eq=False)
class StereoRig:
    """Both cameras' intrinsics and distortion, R and T between them, the image size and unit.

    `rectified` declares the images already rectified (Middlebury, KITTI's rectified frames):
    then rectification is skipped and the geometry comes from K1, K2 and T alone. `rectification`
    (R1, R2, P1, P2, optional) is a rectification saved with the calibration, used instead of
    recomputing it. `size` is (width, height) or None when the file does not say. `source`
    names the file it came from (for messages). Build one with `StereoRig.from_file`, or for an
    already rectified pair known only by its focal length and baseline with `StereoRig.rectified_pair`.
    `centred` puts the principal point at the image centre of whatever size is rectified (K's
    cx and cy then hold only the right camera's offset, doffs).
    """

    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    size: tuple[int, int] | None = None
    unit: str = "m"
    rectified: bool = False
    saved: dict[str, np.ndarray] | None = None         # R1, R2, P1, P2 stored with the calibration
    source: str = "<in memory>"
    centred: bool = False
    _cache: dict[Any, Rectification] = field(default_factory=dict, init=False, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    def __post_init__(self) -> None:
        w = self.source
        set_ = lambda k, v: object.__setattr__(self, k, v)      # noqa: E731  (frozen dataclass normalisation)
        set_("K1", _intrinsics("K1", self.K1, w))
        set_("K2", _intrinsics("K2", self.K2, w))
        set_("D1", _distortion("D1", self.D1, w))
        set_("D2", _distortion("D2", self.D2, w))
        set_("R", _rotation("R", self.R, w))
        t = _matrix("T", self.T, (3,), w)
        if not abs(t[0]) > 0 or abs(t[0]) < max(abs(t[1]), abs(t[2])):
            raise CalibrationError(f"{w}: T = {t.tolist()} is not a horizontal baseline; LiteMatch needs a "
                                   "left-right rig whose cameras are offset mainly along x")
        if t[0] > 0:
            raise CalibrationError(f"{w}: T = {t.tolist()} puts camera 2 to the LEFT of camera 1 (T[0] > 0); "
                                   "swap the left and right cameras (images and calibration)")
        set_("T", t)
        if self.size is not None:
            size = tuple(int(s) for s in self.size)
            if len(size) != 2 or min(size) <= 0:
                raise CalibrationError(f"{w}: image size must be (width, height) > 0, got {self.size}")
            set_("size", size)
        if self.unit not in METRES_PER_UNIT:
            raise CalibrationError(f"{w}: unknown length unit {self.unit!r}; use one of {', '.join(METRES_PER_UNIT)}")
        if abs(t[0]) * METRES_PER_UNIT[self.unit] < MIN_BASELINE_M:
            raise CalibrationError(f"{w}: the baseline is {abs(t[0]):g} {self.unit}, under one micrometre: no stereo "
                                   "camera; check the file's baseline and its unit")
        if self.saved is not None:
            set_("saved", check_rectification(self.saved, w))
        if self.rectified:
            self._check_rectified()

    def __getstate__(self) -> dict[str, Any]:
        """Pickled (to Ray workers, say) without its lock and its cache of rectification maps."""
        return {k: v for k, v in self.__dict__.items() if k not in ("_cache", "_lock")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state, _cache={}, _lock=threading.Lock())

    def _check_rectified(self) -> None:
        if np.abs(self.D1).max(initial=0) or np.abs(self.D2).max(initial=0) or not np.allclose(self.R, np.eye(3)):
            raise CalibrationError(f"{self.source}: a rig declared rectified must have R = I and no distortion")
        if not (np.isclose(self.K1[0, 0], self.K2[0, 0]) and np.isclose(self.K1[1, 1], self.K2[1, 1])
                and np.isclose(self.K1[1, 2], self.K2[1, 2])):
            raise CalibrationError(f"{self.source}: a rectified rig needs the same fx, fy and cy in both cameras, got "
                                   f"K1={self.K1.tolist()} K2={self.K2.tolist()}")

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_file(cls, path: PathLike, path2: PathLike | None = None, *, cameras: tuple[str, str] | None = None,
                  unit: str | None = None) -> "StereoRig":
        """Read a calibration: OpenCV YAML/XML, ROS camera_info YAML, Kalibr camchain, KITTI, Middlebury/ETH3D.

        `path2` is the right camera's file for formats with one file per camera (ROS), or a
        second OpenCV file (intrinsics + extrinsics). `cameras` picks the pair where a file has
        more (KITTI ``("02", "03")``, Kalibr ``("cam0", "cam1")``). `unit` overrides the length
        unit of T (OpenCV files do not say; metres is assumed). See `litematch_sdk.camera.formats`.
        """
        return READERS[0](path, path2, cameras=cameras, unit=unit)

    @classmethod
    def rectified_pair(cls, fx: float, baseline: float, *, cx: float | None = None, cy: float | None = None,
                       doffs: float = 0.0, unit: str = "m", source: str = "--fx/--baseline") -> "StereoRig":
        """An already rectified pair (KITTI-style data): focal length `fx` (px, also fy), `baseline`
        (in `unit`), the left principal point (`cx`, `cy`, px; both None: the image centre,
        ((w - 1) / 2, (h - 1) / 2)) and `doffs` = cx_right - cx_left (px). Depth is then
        ``fx * baseline / (d + doffs)``."""
        if (cx is None) != (cy is None):
            raise CalibrationError(f"{source}: give the principal point's cx and cy together (or neither: the "
                                   "image centre)")
        if not (np.isfinite(doffs)):
            raise CalibrationError(f"{source}: doffs must be a finite number of pixels, got {doffs}")
        x0, y0 = (0.0, 0.0) if cx is None else (float(cx), float(cy))      # type: ignore[arg-type]
        k = lambda x: [[fx, 0.0, x], [0.0, fx, y0], [0.0, 0.0, 1.0]]          # noqa: E731
        return cls(k(x0), [], k(x0 + doffs), [], np.eye(3), [-baseline, 0.0, 0.0], unit=unit, rectified=True,
                   source=source, centred=cx is None)

    # ------------------------------------------------------------------ geometry

    @property
    def baseline(self) -> float:
        """|T|: distance between the optical centres, in `unit`."""
        return float(np.linalg.norm(self.T))

    def check_size(self, size: tuple[int, int]) -> None:
        """Raise unless images of (width, height) `size` fit this calibration."""
        if self.size is not None and tuple(size) != self.size:
            raise CalibrationError(f"the images are {size[0]}x{size[1]} (WxH) but the calibration {self.source} is for "
                                   f"{self.size[0]}x{self.size[1]}; use frames at the calibrated resolution")

    def rectification(self, size: tuple[int, int] | None = None, *, alpha: float = 0.0) -> Rectification:
        """The rectified geometry at (width, height) `size` (default: the rig's), computed once and cached.

        `alpha` is `cv2.stereoRectify`'s free scaling: 0 keeps only valid pixels (no black
        borders, the default), 1 keeps every source pixel.
        """
        size = self.size if size is None else tuple(int(s) for s in size)
        if size is None:
            raise CalibrationError(f"{self.source} does not give the image size; pass the size of the frames")
        self.check_size(size)
        key = (size, float(alpha))
        with self._lock:
            if key not in self._cache:
                self._cache[key] = self._compute(size, alpha)
            return self._cache[key]

    def _compute(self, size: tuple[int, int], alpha: float) -> Rectification:
        if self.rectified:
            centre = np.array([[0, 0, (size[0] - 1) / 2], [0, 0, (size[1] - 1) / 2], [0, 0, 0]]) * self.centred
            p1 = np.hstack([self.K1 + centre, np.zeros((3, 1))])
            p2 = np.hstack([self.K2 + centre, [[self.T[0] * self.K2[0, 0]], [0.0], [0.0]]])
            return Rectification(np.eye(3), np.eye(3), p1, p2, size, unit=self.unit)
        if self.saved is not None:
            s = self.saved
            return Rectification(s["R1"], s["R2"], s["P1"], s["P2"], size, self.K1, self.D1, self.K2, self.D2,
                                 self.unit)
        r1, r2, p1, p2, *_ = cv2.stereoRectify(self.K1, _cv_dist(self.D1), self.K2, _cv_dist(self.D2), size, self.R,
                                               self.T.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
        return Rectification(r1, r2, p1, p2, size, self.K1, self.D1, self.K2, self.D2, self.unit)

    def rectify(self, left: Any, right: Any, *, alpha: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Undistort and rectify a raw pair (numpy images, or paths/PIL read as RGB float32 0..255).

        Arrays keep their dtype and channels. An already-rectified rig returns the images as they are.
        """
        from ..io import load_image

        imgs = [img if isinstance(img, np.ndarray) else load_image(img) for img in (left, right)]
        sizes = [(img.shape[1], img.shape[0]) for img in imgs]
        if sizes[0] != sizes[1]:
            raise CalibrationError(f"left image is {sizes[0][0]}x{sizes[0][1]} but right is "
                                   f"{sizes[1][0]}x{sizes[1][1]} (WxH); a stereo pair has one size")
        return self.rectification(sizes[0], alpha=alpha).remap(*imgs)

    def describe(self) -> dict[str, Any]:
        """Plain facts for metadata and messages."""
        return {"source": self.source, "size": self.size, "unit": self.unit, "rectified": self.rectified,
                "baseline": self.baseline}
