"""Calibration files -> `StereoRig`, one reader per format, and an OpenCV YAML/XML writer.

Formats read (detected from the content):

- OpenCV ``cv2.FileStorage`` YAML/XML/JSON, as ``stereoCalibrate``/``stereoRectify`` users save it:
  K1 D1 K2 D2 R T (also M1/M2, cameraMatrix1/2, dist1/2, distCoeffs1/2), optionally R1 R2 P1 P2 Q,
  the size as ``image_width``/``image_height`` (or ``width``/``height``, ``image_size``) and
  ``unit`` ("m", "cm" or "mm"; metres when absent) and ``rectified`` (1: the frames are already
  rectified; this SDK's writer adds it). Two files (intrinsics + extrinsics) merge.
- ROS ``camera_info`` YAML (camera_calibration_parsers): a left and a right file, or one file
  with ``left:`` and ``right:`` sections. R and T come from the rectification R1, R2, P2.
- Kalibr ``camchain.yaml``: pinhole cameras with radtan or no distortion; any two cameras.
- KITTI ``calib_cam_to_cam.txt``: the rectified pair from ``P_rect_xx``/``S_rect_xx``
  (cameras 02 and 03 by default), baseline = (P_a[0,3] - P_b[0,3]) / f as KITTI's devkit.
- Middlebury / ETH3D ``calib.txt`` (rectified; ``baseline`` in mm, ``doffs`` = cx1 - cx0).
- A rectified-rig file (YAML/JSON: ``fx``, ``baseline``, optional ``cx``/``cy``/``doffs``/size/``unit``),
  stereodemo's JSON, and the OAK-D DepthAI calibration JSON (`litematch_sdk.camera.rig_files`).
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..io import atomic_path
from .rig import READERS, CalibrationError, Rectification, StereoRig
from .rig_files import is_depthai, is_rectified_rig, read_depthai, read_rectified

PathLike = str | os.PathLike
FORMATS = ("OpenCV YAML/XML (cv2.FileStorage: K1 D1 K2 D2 R T), ROS camera_info YAML (left + right), "
           "Kalibr camchain.yaml, KITTI calib_cam_to_cam.txt, Middlebury/ETH3D calib.txt, a rectified-rig "
           "YAML/JSON (fx, baseline[, cx, cy, doffs, width, height, unit]), stereodemo JSON, OAK-D DepthAI JSON")
_OPENCV_KEYS = {"K1": ("K1", "M1", "cameraMatrix1"), "D1": ("D1", "dist1", "distCoeffs1"),
                "K2": ("K2", "M2", "cameraMatrix2"), "D2": ("D2", "dist2", "distCoeffs2"),
                "R": ("R",), "T": ("T",)}
_RECTIFICATION_KEYS = ("R1", "R2", "P1", "P2")
_ROS_KEYS = ("image_width", "image_height", "camera_matrix", "distortion_coefficients",
             "rectification_matrix", "projection_matrix")
_ROS_MODELS = ("plumb_bob", "rational_polynomial")
KITTI_DEFAULT_CAMERAS = ("02", "03")
KALIBR_DEFAULT_CAMERAS = ("cam0", "cam1")


def _missing(path: Path, fmt: str, key: str) -> CalibrationError:
    return CalibrationError(f"{path}: this {fmt} calibration has no {key!r}; add it, or use one of the "
                            f"formats litematch reads: {FORMATS}")


# --------------------------------------------------------------------------- detection

def read_rig(path: PathLike, path2: PathLike | None = None, *, cameras: tuple[str, str] | None = None,
             unit: str | None = None) -> StereoRig:
    """Read a calibration file (or two) as a `StereoRig`; the format is detected (module docstring)."""
    paths = [Path(p) for p in (path, path2) if p is not None]
    for p in paths:
        if not p.is_file():
            raise CalibrationError(f"calibration file not found: {p}")
    fmt, first = _detect(paths[0])
    if cameras is not None and fmt not in ("kitti", "kalibr"):
        raise CalibrationError(f"{paths[0]}: cameras={cameras} only applies to KITTI and Kalibr files, not {fmt}")
    if len(paths) == 2 and fmt not in ("opencv", "ros"):
        raise CalibrationError(f"{paths[0]}: a {fmt} calibration is one file; drop the second ({paths[1]})")
    source = " + ".join(map(str, paths))
    try:
        if fmt == "opencv":
            rig_kw = _read_opencv(paths)
        elif fmt == "ros":
            rig_kw = _read_ros(paths, first)
        elif fmt == "kalibr":
            rig_kw = _read_kalibr(paths[0], first, cameras or KALIBR_DEFAULT_CAMERAS)
        elif fmt == "kitti":
            rig_kw = _read_kitti(paths[0], cameras or KITTI_DEFAULT_CAMERAS)
        elif fmt in ("rectified", "depthai"):
            rig_kw = (read_rectified if fmt == "rectified" else read_depthai)(paths[0], first)
        else:
            rig_kw = _read_middlebury(paths[0])
        if unit is not None:
            rig_kw["unit"] = unit
        return StereoRig(source=source, **rig_kw)
    except CalibrationError:
        raise
    except (TypeError, ValueError, KeyError, IndexError, AttributeError, OverflowError, cv2.error) as e:
        # a value of the wrong type or shape somewhere the reader did not check it: say so, not a traceback
        raise CalibrationError(f"{source}: this {fmt} calibration is malformed ({type(e).__name__}: "
                               f"{str(e)[:200]}); litematch reads {FORMATS}") from None


def _detect(path: Path) -> tuple[str, Any]:
    """(format name, parsed YAML for the YAML formats)."""
    try:
        text = path.read_text(errors="strict")
    except (UnicodeDecodeError, OSError) as e:
        raise CalibrationError(f"cannot read {path} as text ({e}); litematch reads {FORMATS}") from None
    head = text.lstrip()[:200]
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except (ValueError, RecursionError):
            doc = None                             # OpenCV's reader says what is wrong with it
        for fmt, test in (("depthai", is_depthai), ("rectified", is_rectified_rig)):
            if test(doc):
                return fmt, doc
    if path.suffix.lower() in (".xml", ".json") or head.startswith(("%YAML", "<?xml")) or "!!opencv-matrix" in text:
        return "opencv", None
    if re.search(r"^P_rect_\w+:", text, re.M):
        return "kitti", None
    if re.search(r"^cam0\s*=", text, re.M):
        return "middlebury", None
    doc = load_yaml(path, text)
    if isinstance(doc, dict):
        if "camera_matrix" in doc or ("left" in doc and "right" in doc):
            return "ros", doc
        if any(re.fullmatch(r"cam\d+", str(k)) and isinstance(v, dict) and "intrinsics" in v for k, v in doc.items()):
            return "kalibr", doc
        if any(k in doc for k in _OPENCV_KEYS["K1"]):
            return "opencv", None
        if is_rectified_rig(doc):
            return "rectified", doc
    raise CalibrationError(f"{path}: unknown calibration format; litematch reads {FORMATS}")


def load_yaml(path: Path, text: str | None = None) -> Any:
    """The YAML document in `path` (or its `text`) with PyYAML's safe loader, aliases refused.

    No calibration format uses anchors and aliases, and they let ~1 KB of YAML stand for billions
    of items (an "alias bomb": 63 s and 3 GB once traversed), so the first alias is an error.
    """
    import yaml

    class NoAliasLoader(yaml.SafeLoader):
        def compose_node(self, parent: Any, index: Any) -> Any:
            if self.check_event(yaml.AliasEvent):
                event = self.peek_event()
                raise CalibrationError(f"{path}: line {event.start_mark.line + 1} uses a YAML alias "
                                       f"(*{event.anchor}); YAML aliases are refused: calibration files need "
                                       "none, and they can expand a small file to gigabytes. Write the values out")
            return super().compose_node(parent, index)

    if text is None:
        try:
            text = path.read_text(errors="strict")
        except (UnicodeDecodeError, OSError) as e:
            raise CalibrationError(f"cannot read {path} as text ({e}); litematch reads {FORMATS}") from None
    try:
        return yaml.load(text, Loader=NoAliasLoader)        # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as e:
        raise CalibrationError(f"{path} is not valid YAML ({str(e).splitlines()[0]}); "
                               f"litematch reads {FORMATS}") from None


# --------------------------------------------------------------------------- OpenCV FileStorage

def _node_value(node: Any) -> Any:
    if node.isMap():
        return node.mat()
    if node.isSeq():
        return np.array([node.at(i).real() for i in range(node.size())], dtype=np.float64)
    if node.isString():
        return node.string()
    return node.real()


def _read_opencv(paths: list[Path]) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for p in paths:
        try:
            fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        except (cv2.error, SystemError) as e:      # truncated JSON, an XML DOCTYPE, ...: OpenCV's parser gave up
            cause = e if isinstance(e, cv2.error) else (e.__cause__ or e.__context__)
            where = getattr(cause, "func", None) or str(p)       # OpenCV puts "file(line): reason" there
            raise CalibrationError(f"OpenCV cannot parse {p}: {where}; check that the file is complete and "
                                   "plain YAML/XML/JSON (no DOCTYPE)") from None
        try:
            if not fs.isOpened():
                raise CalibrationError(f"OpenCV cannot open {p} as a FileStorage (YAML/XML/JSON) file")
            for key in fs.root().keys():
                values[key] = _node_value(fs.getNode(key))
        except cv2.error as e:
            raise CalibrationError(f"OpenCV cannot parse {p}: {e.err}") from None
        finally:
            fs.release()
    where = paths[0] if len(paths) == 1 else Path(" + ".join(map(str, paths)))
    kw: dict[str, Any] = {}
    for name, aliases in _OPENCV_KEYS.items():
        found = [values[a] for a in aliases if a in values]
        if not found or found[0] is None:
            raise _missing(where, "OpenCV", name if len(aliases) == 1 else f"{name} (or {', '.join(aliases[1:])})")
        kw[name] = found[0]
    kw["size"] = _opencv_size(values)
    kw["unit"] = values.get("unit", "m")
    kw["rectified"] = bool(values.get("rectified", 0))
    saved = [k for k in _RECTIFICATION_KEYS if k in values]
    if saved:
        if len(saved) != len(_RECTIFICATION_KEYS):
            raise _missing(where, "OpenCV", next(k for k in _RECTIFICATION_KEYS if k not in values))
        kw["saved"] = {k: np.asarray(values[k], np.float64).reshape((3, 3) if k[0] == "R" else (3, 4))
                       for k in _RECTIFICATION_KEYS}
        if "Q" in values:
            _check_saved_q(where, kw["saved"], values["Q"])
    return kw


def _opencv_size(values: dict[str, Any]) -> tuple[int, int] | None:
    for wk, hk in (("image_width", "image_height"), ("width", "height")):
        if wk in values and hk in values:
            return int(values[wk]), int(values[hk])
    for key in ("image_size", "imageSize"):
        if key in values:
            return tuple(int(v) for v in np.asarray(values[key]).ravel())        # type: ignore[return-value]
    return None


def _check_saved_q(where: Path, saved: dict[str, np.ndarray], q: Any) -> None:
    mine = Rectification(saved["R1"], saved["R2"], saved["P1"], saved["P2"], (1, 1)).Q
    q = np.asarray(q, np.float64).reshape(4, 4)
    if not np.allclose(q, mine, rtol=1e-6, atol=1e-9 * np.abs(mine).max()):
        raise CalibrationError(f"{where}: Q = {q.tolist()} does not match the saved P1 and P2 (they give "
                               f"{mine.tolist()}); the file mixes two calibrations: re-run stereoRectify")


def write_opencv(path: PathLike, rig: StereoRig, rectification: Rectification | None = None) -> Path:
    """Atomically write `rig` (and optionally its rectification) as an OpenCV FileStorage file.

    The extension picks the format (.yaml/.yml, .xml, .json); `StereoRig.from_file` reads it back.
    """
    with atomic_path(path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        if not fs.isOpened():
            raise CalibrationError(f"OpenCV cannot write {path}; use a .yaml, .yml, .xml or .json name")
        for name in ("K1", "D1", "K2", "D2", "R", "T"):
            value = getattr(rig, name)
            fs.write(name, value.reshape(1, -1) if name[0] in "DT" else value)
        if rig.size is not None:
            fs.write("image_width", rig.size[0])
            fs.write("image_height", rig.size[1])
        fs.write("unit", rig.unit)
        if rig.rectified:
            fs.write("rectified", 1)
        if rectification is not None:
            for name in (*_RECTIFICATION_KEYS, "Q"):
                fs.write(name, getattr(rectification, name))
        fs.release()
    return Path(path)


# --------------------------------------------------------------------------- ROS camera_info

def _ros_matrix(path: Path, cam: dict[str, Any], key: str, shape: tuple[int, int]) -> np.ndarray:
    node = cam[key]
    data = node.get("data") if isinstance(node, dict) else None
    if data is None or len(data) != shape[0] * shape[1]:
        raise CalibrationError(f"{path}: ROS camera_info {key} must be {{rows: {shape[0]}, cols: {shape[1]}, "
                               f"data: [{shape[0] * shape[1]} numbers]}}, got {node!r}")
    return np.asarray(data, np.float64).reshape(shape)


def _ros_camera(path: Path, cam: Any) -> dict[str, Any]:
    if not isinstance(cam, dict):
        raise CalibrationError(f"{path}: a ROS camera_info section must be a mapping, got {type(cam).__name__}")
    for key in _ROS_KEYS:
        if key not in cam:
            raise _missing(path, "ROS camera_info", key)
    model = cam.get("distortion_model", "plumb_bob")
    if model not in _ROS_MODELS:
        raise CalibrationError(f"{path}: distortion_model {model!r} is not supported; litematch reads "
                               f"{', '.join(_ROS_MODELS)} (OpenCV's pinhole model)")
    d = cam["distortion_coefficients"].get("data") if isinstance(cam["distortion_coefficients"], dict) else None
    if d is None:
        raise _missing(path, "ROS camera_info", "distortion_coefficients.data")
    return {"K": _ros_matrix(path, cam, "camera_matrix", (3, 3)), "D": np.asarray(d, np.float64),
            "R": _ros_matrix(path, cam, "rectification_matrix", (3, 3)),
            "P": _ros_matrix(path, cam, "projection_matrix", (3, 4)),
            "size": (int(cam["image_width"]), int(cam["image_height"]))}


def _read_ros(paths: list[Path], first: Any) -> dict[str, Any]:
    if "left" in first and "right" in first:
        if len(paths) == 2:
            raise CalibrationError(f"{paths[0]} already holds left and right; drop the second file ({paths[1]})")
        left, right = _ros_camera(paths[0], first["left"]), _ros_camera(paths[0], first["right"])
        where = (paths[0], paths[0])
    else:
        if len(paths) != 2:
            raise CalibrationError(f"{paths[0]} is one camera's ROS camera_info; also give the right camera's "
                                   "file (StereoRig.from_file(left, right) / --calib LEFT --calib RIGHT)")
        left = _ros_camera(paths[0], first)
        right = _ros_camera(paths[1], load_yaml(paths[1]))
        where = (paths[0], paths[1])
    if left["size"] != right["size"]:
        raise CalibrationError(f"mismatched image size: {where[0]} is {left['size'][0]}x{left['size'][1]} but "
                               f"{where[1]} is {right['size'][0]}x{right['size'][1]}; both cameras must share one size")
    saved = {"R1": left["R"], "R2": right["R"], "P1": left["P"], "P2": right["P"]}
    p2 = saved["P2"]
    t = saved["R2"].T @ np.array([p2[0, 3] / p2[0, 0], 0.0, 0.0])      # X2 = R2ᵀ (R1 X1 + (Tx, 0, 0))
    kw = {"K1": left["K"], "D1": left["D"], "K2": right["K"], "D2": right["D"], "R": saved["R2"].T @ saved["R1"],
          "T": t, "size": left["size"], "unit": "m"}
    identity = (not np.abs(np.r_[left["D"], right["D"]]).max(initial=0)
                and all(np.allclose(saved[k], np.eye(3)) for k in ("R1", "R2"))
                and np.allclose(left["K"], saved["P1"][:, :3]) and np.allclose(right["K"], p2[:, :3]))
    return {**kw, "rectified": True} if identity else {**kw, "saved": saved}


# --------------------------------------------------------------------------- Kalibr

def _kalibr_camera(path: Path, doc: dict[str, Any], name: str) -> dict[str, Any]:
    if name not in doc:
        cams = sorted(k for k in doc if re.fullmatch(r"cam\d+", str(k)))
        raise CalibrationError(f"{path}: no camera {name!r} in this Kalibr camchain; it has {', '.join(cams)}")
    cam = doc[name]
    if not isinstance(cam, dict):
        raise CalibrationError(f"{path}: Kalibr camera {name} must be a mapping (camera_model, intrinsics, ...), "
                               f"got {type(cam).__name__}")
    for key in ("intrinsics", "resolution"):
        if key not in cam:
            raise _missing(path, "Kalibr", f"{name}.{key}")
    if cam.get("camera_model", "pinhole") != "pinhole":
        raise CalibrationError(f"{path}: {name} is a {cam['camera_model']!r} camera; litematch reads pinhole ones")
    model = cam.get("distortion_model", "none")
    if model not in ("radtan", "none"):
        raise CalibrationError(f"{path}: {name} uses distortion_model {model!r}; litematch reads radtan (and none)")
    fu, fv, pu, pv = np.asarray(cam["intrinsics"], np.float64)
    d = np.asarray(cam.get("distortion_coeffs", []) if model == "radtan" else [], np.float64)
    return {"K": np.array([[fu, 0, pu], [0, fv, pv], [0, 0, 1]]), "D": d,
            "size": tuple(int(v) for v in cam["resolution"])}


def _kalibr_pose(path: Path, doc: dict[str, Any], index: int) -> np.ndarray:
    """The 4x4 transform from cam0's frame to cam<index>'s, chaining T_cn_cnm1."""
    pose = np.eye(4)
    for k in range(1, index + 1):
        cam = doc.get(f"cam{k}") or {}
        if not isinstance(cam, dict):
            raise CalibrationError(f"{path}: Kalibr camera cam{k} must be a mapping, got {type(cam).__name__}")
        if "T_cn_cnm1" not in cam:
            raise _missing(path, "Kalibr", f"cam{k}.T_cn_cnm1")
        pose = np.asarray(cam["T_cn_cnm1"], np.float64).reshape(4, 4) @ pose
    return pose


def _read_kalibr(path: Path, doc: dict[str, Any], cameras: tuple[str, str]) -> dict[str, Any]:
    a, b = (_kalibr_camera(path, doc, c) for c in cameras)
    if a["size"] != b["size"]:
        raise CalibrationError(f"{path}: mismatched image size: {cameras[0]} is {a['size']} but {cameras[1]} is "
                               f"{b['size']}; both cameras must share one resolution")
    ia, ib = (int(c[3:]) for c in cameras)
    rel = _kalibr_pose(path, doc, ib) @ np.linalg.inv(_kalibr_pose(path, doc, ia))
    return {"K1": a["K"], "D1": a["D"], "K2": b["K"], "D2": b["D"], "R": rel[:3, :3], "T": rel[:3, 3],
            "size": a["size"], "unit": "m"}


# --------------------------------------------------------------------------- KITTI

def _read_kitti(path: Path, cameras: tuple[str, str]) -> dict[str, Any]:
    values: dict[str, np.ndarray] = {}
    for line in path.read_text().splitlines():
        key, sep, rest = line.partition(":")
        if sep and key.strip() != "calib_time":
            try:
                values[key.strip()] = np.array(rest.split(), dtype=np.float64)
            except ValueError:
                raise CalibrationError(f"{path}: {key.strip()} has a non-numeric value: {rest.strip()!r}") from None
    need = [f"P_rect_{c}" for c in cameras] + [f"S_rect_{cameras[0]}"]
    for key in need:
        if key not in values:
            raise _missing(path, "KITTI", key)
    pa, pb = (values[f"P_rect_{c}"].reshape(3, 4) for c in cameras)
    size = tuple(int(v) for v in values[f"S_rect_{cameras[0]}"])
    other = values.get(f"S_rect_{cameras[1]}")
    if other is not None and tuple(int(v) for v in other) != size:
        raise CalibrationError(f"{path}: mismatched image size: S_rect_{cameras[0]} = {size} but S_rect_{cameras[1]} = "
                               f"{tuple(int(v) for v in other)}")
    tx = (pb[0, 3] - pa[0, 3]) / pa[0, 0]       # x offset of camera b from camera a (negative: b is right of a)
    zero = np.zeros(5)
    return {"K1": pa[:, :3], "D1": zero, "K2": pb[:, :3], "D2": zero, "R": np.eye(3), "T": [tx, 0.0, 0.0],
            "size": size, "unit": "m", "rectified": True}


# --------------------------------------------------------------------------- Middlebury / ETH3D

def _calib_value(value: str) -> Any:
    if value.startswith("["):
        return np.array([row.split() for row in value.strip("[]").split(";")], dtype=np.float64)
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            pass
    return value


def parse_calib(path: PathLike) -> dict[str, Any]:
    """Parse a Middlebury/ETH3D ``calib.txt`` (``key=value`` lines).

    Matrices (``cam0=[f 0 cx; 0 f cy; 0 0 1]``) become 3x3 float arrays, integers
    int, other numbers float, anything else stays a string; ``fx`` is added as ``cam0[0, 0]`` (when
    cam0 is a 3x3 matrix).
    """
    calib: dict[str, Any] = {}
    for line in Path(path).read_text().splitlines():
        key, sep, value = (s.strip() for s in line.partition("="))
        if not sep:
            continue
        calib[key] = _calib_value(value)
    if isinstance(calib.get("cam0"), np.ndarray) and calib["cam0"].shape == (3, 3):
        calib["fx"] = float(calib["cam0"][0, 0])
    return calib


def _read_middlebury(path: Path) -> dict[str, Any]:
    calib = parse_calib(path)
    for key in ("cam0", "cam1", "baseline"):
        if key not in calib:
            raise _missing(path, "Middlebury/ETH3D", key)
    k1, k2 = calib["cam0"], calib["cam1"]
    for key in ("cam0", "cam1"):
        if not (isinstance(calib[key], np.ndarray) and calib[key].shape == (3, 3)):
            raise CalibrationError(f"{path}: {key} must be a 3x3 matrix [fx 0 cx; 0 fy cy; 0 0 1], got "
                                   f"{str(calib[key])[:80]!r}")
    if "doffs" in calib and not np.isclose(float(calib["doffs"]), k2[0, 2] - k1[0, 2], atol=1e-3):
        raise CalibrationError(f"{path}: doffs={calib['doffs']} but cam1 cx - cam0 cx = {k2[0, 2] - k1[0, 2]:g}; "
                               "the file is inconsistent")
    size = (int(calib["width"]), int(calib["height"])) if "width" in calib and "height" in calib else None
    zero = np.zeros(5)
    return {"K1": k1, "D1": zero, "K2": k2, "D2": zero, "R": np.eye(3), "T": [-float(calib["baseline"]), 0.0, 0.0],
            "size": size, "unit": "mm", "rectified": True}


READERS.append(read_rig)            # StereoRig.from_file reads with it
