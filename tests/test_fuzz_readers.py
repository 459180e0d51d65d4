"""Property-based tests (Hypothesis) over every reader a user's bytes reach: images, disparity files,
calibration files of every format, batch manifests, a folder dataset's ground truth and the
multipart upload of `litematch serve`.

Each reader gets valid inputs (which must read back as written) and broken ones (truncated,
overwritten, random bytes, well-formed documents with values of the wrong kind). A reader may
succeed or raise its documented error (`ImageError`, `CalibrationError`, `PairingError`,
`DatasetError`; a 4xx JSON answer from serve); anything else fails the test, as does an input
that takes more than `DEADLINE_S` or a file left behind. `FUZZ_EXAMPLES` inputs per reader here
(seconds in CI); ``python benchmarks/fuzz_readers.py`` runs many more and prints the counts.
"""
from __future__ import annotations

import io
import json
import os
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis", reason="needs the test extra (hypothesis)")
import hypothesis.extra.numpy as hnp  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from helpers import D1, D2, K1, K2, R, T  # noqa: E402
from litematch_sdk.camera import CalibrationError, StereoRig, write_opencv  # noqa: E402
from litematch_sdk.data.datasets import DatasetError, open_dataset  # noqa: E402
from litematch_sdk.io import ImageError, read_array, read_disparity, write_pfm  # noqa: E402
from litematch_sdk.io.pairing import PairingError, read_manifest  # noqa: E402

FUZZ_EXAMPLES = int(os.environ.get("LITEMATCH_FUZZ_EXAMPLES", "60"))
DEADLINE_S = 10.0
FUZZ = settings(max_examples=FUZZ_EXAMPLES, deadline=timedelta(seconds=DEADLINE_S), database=None,
                derandomize=not os.environ.get("LITEMATCH_FUZZ_RANDOM"),
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
#: Inputs tried per reader, and how many of them it refused with its documented error.
TRIED: Counter[str] = Counter()
REFUSED: Counter[str] = Counter()


@pytest.fixture(scope="module", autouse=True)
def _report() -> Iterator[None]:
    yield
    if os.environ.get("LITEMATCH_FUZZ_REPORT"):
        Path(os.environ["LITEMATCH_FUZZ_REPORT"]).write_text(json.dumps({"tried": TRIED, "refused": REFUSED}))


def attempt(reader: str, call: Callable[[Path], Any], files: dict[str, bytes], errors: tuple[type, ...]) -> Any:
    """Write `files` into a fresh folder, run ``call(folder)``: its result, or None when it raised one of
    `errors`. Fails on any other exception, a slow input, or a file the call left behind."""
    with tempfile.TemporaryDirectory(prefix="litematch-fuzz-") as tmp:
        root = Path(tmp)
        for name, data in files.items():
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            (root / name).write_bytes(data)
        before = sorted(p.relative_to(root) for p in root.rglob("*"))
        TRIED[reader] += 1
        t0 = time.perf_counter()
        try:
            return call(root)
        except errors:
            REFUSED[reader] += 1
            return None
        finally:
            assert time.perf_counter() - t0 < DEADLINE_S, f"{reader} took over {DEADLINE_S} s"
            assert sorted(p.relative_to(root) for p in root.rglob("*")) == before, f"{reader} wrote a file"


@st.composite
def broken(draw: st.DrawFn, valid: bytes) -> bytes:
    """`valid` truncated, with bytes overwritten or inserted, or replaced by random bytes."""
    how = draw(st.sampled_from(["truncate", "overwrite", "insert", "random"]))
    if how == "random" or not valid:
        return draw(st.binary(max_size=256))
    at = draw(st.integers(0, len(valid) - 1))
    if how == "truncate":
        return valid[:at]
    chunk = draw(st.binary(min_size=1, max_size=16))
    return valid[:at] + chunk + valid[at + (len(chunk) if how == "overwrite" else 0):]


# --------------------------------------------------------------------------- images

IMAGE_ARRAYS = st.tuples(st.integers(1, 12), st.integers(1, 12), st.sampled_from([1, 3, 4]),
                         st.sampled_from([np.uint8, np.uint16])).flatmap(
    lambda s: hnp.arrays(s[3], (s[0], s[1], s[2])))


def encoded(arr: np.ndarray, fmt: str) -> bytes:
    """`arr` (BGR(A) channel order, as OpenCV writes) as the bytes of a `fmt` file."""
    img = arr[:, :, 0] if arr.shape[2] == 1 else arr
    if fmt == ".jpg":
        img = img.astype(np.uint8) if img.ndim == 2 else img[:, :, :3].astype(np.uint8)
    if fmt == ".pfm":
        img = img.astype(np.float32) if img.ndim == 2 else img[:, :, :3].astype(np.float32)
    ok, buf = cv2.imencode(fmt, img)
    assert ok
    return buf.tobytes()


@FUZZ
@given(arr=IMAGE_ARRAYS, fmt=st.sampled_from([".png", ".jpg", ".pfm"]))
def test_images_that_encode_read_back(arr: np.ndarray, fmt: str) -> None:
    got = attempt("image (valid PNG/JPEG/PFM)", lambda d: read_array(d / f"x{fmt}"), {f"x{fmt}": encoded(arr, fmt)},
                  ())
    h, w, c = arr.shape
    assert got.shape == (h, w, 1 if c == 1 else 3)
    if fmt == ".png":                                        # lossless: the very values, BGR -> RGB, alpha gone
        want = arr[:, :, :1] if c == 1 else arr[:, :, 2::-1]
        np.testing.assert_array_equal(got, want)


@FUZZ
@given(data=st.data(), arr=IMAGE_ARRAYS, fmt=st.sampled_from([".png", ".jpg", ".pfm", ".bmp", ".tif"]))
def test_broken_images_are_refused_with_image_error(data: st.DataObject, arr: np.ndarray, fmt: str) -> None:
    raw = data.draw(broken(encoded(arr, fmt if fmt != ".tif" else ".png")))
    got = attempt("image (broken)", lambda d: read_array(d / f"x{fmt}"), {f"x{fmt}": raw}, (ImageError,))
    assert got is None or (got.ndim == 3 and got.shape[2] in (1, 3))


# --------------------------------------------------------------------------- disparity files

DISPARITIES = st.tuples(st.integers(1, 10), st.integers(1, 10)).flatmap(lambda s: hnp.arrays(
    np.float32, s, elements=st.floats(0, 255.5, width=32) | st.just(np.inf)))     # KITTI PNGs end at 65535/256


def disparity_bytes(disp: np.ndarray, fmt: str) -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"d{fmt}"
        if fmt == ".pfm":
            write_pfm(path, disp)
        elif fmt == ".npy":
            np.save(path, disp)
        else:
            cv2.imwrite(str(path), np.where(np.isfinite(disp), np.rint(disp * 256), 0).astype(np.uint16))
        return path.read_bytes()


@FUZZ
@given(disp=DISPARITIES, fmt=st.sampled_from([".pfm", ".npy", ".png"]))
def test_disparity_files_read_back(disp: np.ndarray, fmt: str) -> None:
    d, valid = attempt("disparity (valid PFM/NPY/PNG16)", lambda p: read_disparity(p / f"d{fmt}"),
                       {f"d{fmt}": disparity_bytes(disp, fmt)}, ())
    stored = disp if fmt != ".png" else np.rint(np.where(np.isfinite(disp), disp, 0) * 256) / 256
    np.testing.assert_array_equal(valid, np.isfinite(stored) & (stored > 0))
    np.testing.assert_array_equal(d[valid], stored[valid])


@FUZZ
@given(data=st.data(), disp=DISPARITIES, fmt=st.sampled_from([".pfm", ".npy", ".png"]))
def test_broken_disparity_files_are_refused_with_image_error(data: st.DataObject, disp: np.ndarray,
                                                            fmt: str) -> None:
    raw = data.draw(broken(disparity_bytes(disp, fmt)))
    attempt("disparity (broken)", lambda p: read_disparity(p / f"d{fmt}"), {f"d{fmt}": raw}, (ImageError,))


@FUZZ
@given(data=st.data(), disp=DISPARITIES, fmt=st.sampled_from([".pfm", ".npy", ".png"]))
def test_a_folder_dataset_with_broken_ground_truth_is_refused_up_front(data: st.DataObject, disp: np.ndarray,
                                                                       fmt: str) -> None:
    h, w = disp.shape
    img = encoded(np.full((h, w, 3), 128, np.uint8), ".png")
    gt = data.draw(broken(disparity_bytes(disp, fmt)) | st.just(disparity_bytes(disp, fmt)))
    files = {"left/a_left.png": img, "right/a_right.png": img, f"disp/a{fmt}": gt}
    attempt("folder dataset", lambda d: open_dataset("folder", d)[0], files, (DatasetError, ImageError))


# --------------------------------------------------------------------------- calibration files

def calibration_files() -> dict[str, bytes]:
    """One valid file of every calibration format, for one rig."""
    rig = StereoRig(K1, D1, K2, D2, R, T, size=(320, 240))
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in (".yaml", ".xml", ".json"):
            write_opencv(Path(tmp) / f"cv{suffix}", rig)
        files = {f"cv{s}": (Path(tmp) / f"cv{s}").read_bytes() for s in (".yaml", ".xml", ".json")}
    g = rig.rectification()
    ros = "".join(f"{side}:\n  image_width: 320\n  image_height: 240\n  distortion_model: plumb_bob\n"
                  f"  camera_matrix: {{rows: 3, cols: 3, data: {k.ravel().tolist()}}}\n"
                  f"  distortion_coefficients: {{rows: 1, cols: 5, data: {d.tolist()}}}\n"
                  f"  rectification_matrix: {{rows: 3, cols: 3, data: {r.ravel().tolist()}}}\n"
                  f"  projection_matrix: {{rows: 3, cols: 4, data: {p.ravel().tolist()}}}\n"
                  for side, k, d, r, p in (("left", K1, D1, g.R1, g.P1), ("right", K2, D2, g.R2, g.P2)))
    kalibr = "".join(f"cam{i}:\n  camera_model: pinhole\n  intrinsics: [{k[0, 0]}, {k[1, 1]}, {k[0, 2]}, {k[1, 2]}]\n"
                     f"  distortion_model: radtan\n  distortion_coeffs: {d[:4].tolist()}\n  resolution: [320, 240]\n"
                     + (f"  T_cn_cnm1: {np.vstack([np.hstack([R, T[:, None]]), [0, 0, 0, 1]]).tolist()}\n" if i else "")
                     for i, (k, d) in enumerate(((K1, D1), (K2, D2))))
    kitti = ("S_rect_02: 320 240\nP_rect_02: 300 0 158 0 0 300 121 0 0 0 1 0\n"
             "S_rect_03: 320 240\nP_rect_03: 300 0 158 -36 0 300 121 0 0 0 1 0\n")
    middlebury = "cam0=[700 0 300; 0 700 200; 0 0 1]\ncam1=[700 0 304.5; 0 700 200; 0 0 1]\ndoffs=4.5\nbaseline=200\n" \
                 "width=640\nheight=400\n"
    depthai = {"cameraData": [[1, {"intrinsicMatrix": K1.tolist(), "distortionCoeff": D1.tolist() + [0.0] * 9,
                                   "width": 320, "height": 240,
                                   "extrinsics": {"rotationMatrix": R.tolist(), "toCameraSocket": 2,
                                                  "translation": dict(zip("xyz", (T * 100).tolist()))}}],
                              [2, {"intrinsicMatrix": K2.tolist(), "distortionCoeff": D2.tolist() + [0.0] * 9,
                                   "width": 320, "height": 240, "extrinsics": {}}]]}
    return {**files, "ros.yaml": ros.encode(), "camchain.yaml": kalibr.encode(), "calib_cam_to_cam.txt": kitti.encode(),
            "calib.txt": middlebury.encode(), "rig.yaml": b"fx: 700\nbaseline: 0.12\ncx: 300\ncy: 200\n",
            "stereodemo.json": json.dumps({"fx": 700, "cx0": 300, "cx1": 304, "cy": 200, "baseline_meters": 0.1,
                                           "width": 640, "height": 400}).encode(),
            "depthai.json": json.dumps(depthai).encode()}


CALIBRATIONS = calibration_files()
JSON_VALUES = st.recursive(st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True)
                           | st.text(max_size=8),
                           lambda kids: st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=6), kids,
                                                                                      max_size=4), max_leaves=12)


def test_every_calibration_template_reads() -> None:
    for name, data in CALIBRATIONS.items():
        assert attempt("calibration (valid)", lambda d: StereoRig.from_file(d / name), {name: data}, ()) is not None


@FUZZ
@given(data=st.data(), name=st.sampled_from(sorted(CALIBRATIONS)))
def test_broken_calibration_files_are_refused_with_calibration_error(data: st.DataObject, name: str) -> None:
    raw = data.draw(broken(CALIBRATIONS[name]))
    attempt("calibration (broken bytes)", lambda d: StereoRig.from_file(d / name), {name: raw}, (CalibrationError,))


@FUZZ
@given(data=st.data(), name=st.sampled_from(["ros.yaml", "camchain.yaml", "rig.yaml", "stereodemo.json",
                                             "depthai.json", "cv.json"]))
def test_calibration_documents_with_values_of_the_wrong_kind(data: st.DataObject, name: str) -> None:
    """A well-formed document of the format whose values (one key, or all) are replaced by anything JSON holds."""
    doc = json.loads(json.dumps(__import__("yaml").safe_load(CALIBRATIONS[name])))
    keys = sorted(doc)
    for key in data.draw(st.lists(st.sampled_from(keys), min_size=1, max_size=len(keys), unique=True)):
        doc[key] = data.draw(JSON_VALUES)
    raw = json.dumps(doc).encode()
    attempt("calibration (wrong values)", lambda d: StereoRig.from_file(d / name), {name: raw}, (CalibrationError,))


# --------------------------------------------------------------------------- manifests

MANIFEST_LINES = st.lists(st.text(max_size=40) | JSON_VALUES.map(json.dumps)
                          | st.fixed_dictionaries({"left": JSON_VALUES | st.text(max_size=8),
                                                   "right": JSON_VALUES | st.text(max_size=8)}).map(json.dumps),
                          max_size=6)


@FUZZ
@given(lines=MANIFEST_LINES, suffix=st.sampled_from([".csv", ".jsonl"]), header=st.booleans(),
       junk=st.binary(max_size=8))
def test_manifest_entries_are_read_or_refused_with_pairing_error(lines: list[str], suffix: str, header: bool,
                                                                 junk: bytes) -> None:
    text = ("left,right,name\n" if header and suffix == ".csv" else "") + "\n".join(lines)
    pairs = attempt("manifest", lambda d: read_manifest(d / f"m{suffix}"), {f"m{suffix}": text.encode() + junk},
                    (PairingError,))
    assert pairs is None or all(p.left.name and p.right.name and isinstance(p.name, str) for p in pairs)


# --------------------------------------------------------------------------- the multipart upload

@pytest.fixture(scope="module")
def api() -> Iterator[Any]:
    pytest.importorskip("fastapi", reason="needs the serve extra")
    from fastapi.testclient import TestClient

    from helpers import GatedBackend
    from litematch_sdk import StereoMatcher
    from litematch_sdk.serve import ServeSettings, create_app

    backend = GatedBackend()
    backend.gate.set()
    app = create_app({"gated": StereoMatcher.from_backend(backend, model="gated")},
                     ServeSettings(max_image_pixels=100_000, max_body_bytes=1 << 20))
    with TestClient(app, base_url="http://127.0.0.1", raise_server_exceptions=False) as c:
        yield c


PNG_PAIR = [encoded(np.full((40, 48, 3), v, np.uint8), ".png") for v in (60, 200)]
FORM_VALUES = st.dictionaries(st.sampled_from(["output", "cmap", "scale", "max_side", "iters", "colorbar",
                                               "confidence", "model"]),
                              st.sampled_from(["png", "npy", "pfm", "json", "turbo", "0.5", "-1", "0", "true",
                                               "1e309", "nan", "gated"]) | st.text(max_size=10), max_size=4)


@FUZZ
@given(data=st.data(), form=FORM_VALUES)
def test_every_upload_gets_an_answer_or_a_json_4xx(api: Any, data: st.DataObject, form: dict[str, str]) -> None:
    left = data.draw(st.just(PNG_PAIR[0]) | broken(PNG_PAIR[0]))
    right = data.draw(st.just(PNG_PAIR[1]) | broken(PNG_PAIR[1]) | st.binary(max_size=64))
    before = set(os.listdir(tempfile.gettempdir()))
    TRIED["serve upload"] += 1
    r = api.post("/v1/disparity", files={"left": ("l.png", left), "right": ("r.png", right)}, data=form)
    assert r.status_code in (200, 400, 413, 422), (r.status_code, r.text)
    if r.status_code != 200:
        REFUSED["serve upload"] += 1
        assert r.json()["error"]["code"] and r.json()["error"]["message"]
    assert not {n for n in set(os.listdir(tempfile.gettempdir())) - before if n.startswith("litematch-serve-")}
    io.BytesIO(r.content)                                                        # the body is whole bytes
