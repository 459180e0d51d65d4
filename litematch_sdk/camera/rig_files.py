"""Two small calibration formats: the minimal rectified-rig file and the OAK-D (DepthAI) calibration JSON.

**Rectified-rig file** (YAML or JSON): an already rectified pair by its focal length and baseline,
what ``litematch infer --fx --baseline`` takes on the command line::

    fx: 700.0          # rectified focal length, px (also fy)
    baseline: 0.12     # distance between the optical centres, in `unit`
    unit: m            # optional: m (default), cm or mm
    cx: 319.5          # optional, with cy: the left principal point, px (default: the image centre)
    cy: 239.5
    doffs: 0.0         # optional: cx_right - cx_left, px
    width: 640         # optional, with height (or size: [640, 480]): the frames it is for
    height: 480

stereodemo's calibration JSON (``fx``, ``fy``, ``cx0``, ``cx1``, ``cy``, ``baseline_meters``,
``width``, ``height``) is the same rig: ``cx = cx0``, ``doffs = cx1 - cx0``, metres.

**DepthAI JSON** (``device.readCalibration().eepromToJsonFile(path)`` on an OAK-D): the raw left
and right cameras of ``stereoRectificationData`` (sockets 1 and 2 unless it names others), each
with ``intrinsicMatrix``, ``distortionCoeff`` (14 coefficients, OpenCV's rational + thin-prism +
tilt order), ``width``/``height``; the left camera's ``extrinsics`` to the right one give R and T
(``translation`` in centimetres), rectified by OpenCV like any raw rig.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .rig import CalibrationError, StereoRig

#: Keys that make a YAML/JSON document a rectified-rig file (the stereodemo spelling included).
RECTIFIED_KEYS = (("fx", "baseline"), ("fx", "baseline_meters"))
_STEREODEMO = ("cx0", "cx1", "cy")
_DEPTHAI_SOCKETS = (1, 2)


def is_rectified_rig(doc: Any) -> bool:
    return isinstance(doc, dict) and any(all(k in doc for k in keys) for keys in RECTIFIED_KEYS)


def is_depthai(doc: Any) -> bool:
    return isinstance(doc, dict) and isinstance(doc.get("cameraData"), list)


def _number(path: Path, doc: dict[str, Any], key: str, default: float | None = None) -> float | None:
    value = doc.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise CalibrationError(f"{path}: {key} must be a finite number, got {value!r}")
    return float(value)


def _size(path: Path, doc: dict[str, Any]) -> tuple[int, int] | None:
    if "size" in doc:
        size = doc["size"]
        if not (isinstance(size, (list, tuple)) and len(size) == 2):
            raise CalibrationError(f"{path}: size must be [width, height], got {size!r}")
        return int(size[0]), int(size[1])
    if ("width" in doc) != ("height" in doc):
        raise CalibrationError(f"{path}: give width and height together (or size: [width, height])")
    return None if "width" not in doc else (int(doc["width"]), int(doc["height"]))


def read_rectified(path: Path, doc: dict[str, Any]) -> dict[str, Any]:
    """The StereoRig fields of a rectified-rig file (or stereodemo JSON) `doc` read from `path`."""
    fx = _number(path, doc, "fx")
    if not fx or fx <= 0:
        raise CalibrationError(f"{path}: fx must be the positive focal length in pixels, got {doc.get('fx')!r}")
    if "baseline_meters" in doc:
        if not all(k in doc for k in _STEREODEMO):
            raise CalibrationError(f"{path}: a stereodemo calibration needs {', '.join(_STEREODEMO)} beside fx and "
                                   "baseline_meters")
        cx, cy = _number(path, doc, "cx0"), _number(path, doc, "cy")
        baseline, doffs, unit = _number(path, doc, "baseline_meters"), _number(path, doc, "cx1") - cx, "m"
    else:
        cx, cy = _number(path, doc, "cx"), _number(path, doc, "cy")
        baseline, doffs, unit = _number(path, doc, "baseline"), _number(path, doc, "doffs", 0.0), doc.get("unit", "m")
    if not baseline or baseline <= 0:
        raise CalibrationError(f"{path}: the baseline must be a positive length, got {baseline!r}")
    rig = StereoRig.rectified_pair(fx, baseline, cx=cx, cy=cy, doffs=doffs, unit=str(unit), source=str(path))
    fields = ("K1", "D1", "K2", "D2", "R", "T", "unit", "rectified", "centred")
    return {**{f: getattr(rig, f) for f in fields}, "size": _size(path, doc)}


def _camera(path: Path, doc: dict[str, Any], socket: int) -> dict[str, Any]:
    for entry in doc["cameraData"]:
        if isinstance(entry, list) and len(entry) == 2 and entry[0] == socket and isinstance(entry[1], dict):
            return entry[1]
    raise CalibrationError(f"{path}: this DepthAI calibration has no camera on socket {socket} in cameraData")


def read_depthai(path: Path, doc: dict[str, Any]) -> dict[str, Any]:
    """The StereoRig fields of a DepthAI calibration JSON `doc` read from `path`."""
    rect = doc.get("stereoRectificationData") or {}
    sockets = (rect.get("leftCameraSocket", _DEPTHAI_SOCKETS[0]), rect.get("rightCameraSocket", _DEPTHAI_SOCKETS[1]))
    left, right = (_camera(path, doc, s) for s in sockets)
    ext = left.get("extrinsics") or {}
    if ext.get("toCameraSocket") != sockets[1]:
        raise CalibrationError(f"{path}: the left camera's extrinsics (socket {sockets[0]}) do not lead to the right "
                               f"camera (socket {sockets[1]}); export the calibration of a stereo OAK device")
    t = ext.get("translation") or {}
    sizes = {(c.get("width"), c.get("height")) for c in (left, right)}
    if len(sizes) != 1:
        raise CalibrationError(f"{path}: the left and right cameras differ in size {sorted(sizes)}")
    return {"K1": left.get("intrinsicMatrix"), "D1": left.get("distortionCoeff"),
            "K2": right.get("intrinsicMatrix"), "D2": right.get("distortionCoeff"),
            "R": ext.get("rotationMatrix"), "T": [t.get("x"), t.get("y"), t.get("z")], "unit": "cm",
            "size": sizes.pop()}
