"""The minimal rectified-rig file (YAML/JSON), stereodemo's JSON and the OAK-D DepthAI JSON read as the
rigs they describe, wherever a calibration is taken (infer --calib, info --calib, serve --rig)."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from helpers import D1, D2, K1, K2, H, R, T, W
from litematch_sdk.camera import CalibrationError, StereoRig
from litematch_sdk.cli import main

#: A rectified rig: fx 700 px, principal point (300, 200), doffs 4.5 px, baseline 200 mm, 640x400.
MIDDLEBURY = ("cam0=[700 0 300; 0 700 200; 0 0 1]\ncam1=[700 0 304.5; 0 700 200; 0 0 1]\n"
              "doffs=4.5\nbaseline=200\nwidth=640\nheight=400\n")
RIG_YAML = "fx: 700\nbaseline: 200\nunit: mm\ncx: 300\ncy: 200\ndoffs: 4.5\nwidth: 640\nheight: 400\n"


def test_a_rectified_rig_file_is_the_rig_of_every_other_format(tmp_path: Path) -> None:
    (tmp_path / "calib.txt").write_text(MIDDLEBURY)
    (tmp_path / "rig.yaml").write_text(RIG_YAML)
    (tmp_path / "rig.json").write_text(json.dumps({"fx": 700, "baseline": 0.2, "cx": 300, "cy": 200, "doffs": 4.5,
                                                   "size": [640, 400]}))
    demo = {"width": 640, "height": 400, "fx": 700.0, "fy": 700.0, "cx0": 300.0, "cx1": 304.5, "cy": 200.0,
            "baseline_meters": 0.2, "depth_range": [0.3, 20.0], "left_image_rect_normalized": [0, 0, 1, 1]}
    (tmp_path / "stereodemo.json").write_text(json.dumps(demo))
    want = StereoRig.from_file(tmp_path / "calib.txt").rectification()
    for name, metres in (("rig.yaml", 1e-3), ("rig.json", 1.0), ("stereodemo.json", 1.0)):
        rig = StereoRig.from_file(tmp_path / name)
        assert rig.rectified and rig.size == (640, 400), name
        g = rig.rectification()
        assert (g.focal, g.cx, g.cy, g.doffs) == pytest.approx((700.0, 300.0, 200.0, 4.5)), name
        assert g.baseline * metres == pytest.approx(want.baseline * 1e-3), name
    centred = tmp_path / "centred.yaml"
    centred.write_text("fx: 500\nbaseline: 0.1\n")                 # no size, no principal point: any frames
    g = StereoRig.from_file(centred).rectification((101, 61))
    assert (g.cx, g.cy, g.baseline, g.unit) == (50.0, 30.0, 0.1, "m")


def depthai_json(t_cm: tuple[float, float, float]) -> dict:
    """An OAK-D calibration as DepthAI's eepromToJsonFile writes it, for the helpers' raw rig."""
    def cam(k: np.ndarray, d: np.ndarray, to: int | None) -> dict:
        ext = {"rotationMatrix": R.tolist(), "toCameraSocket": to,
               "translation": dict(zip("xyz", t_cm)), "specTranslation": dict(zip("xyz", t_cm))} if to else \
            {"rotationMatrix": np.eye(3).tolist(), "toCameraSocket": -1, "translation": {"x": 0, "y": 0, "z": 0}}
        return {"cameraType": 0, "distortionCoeff": list(d) + [0.0] * (14 - len(d)), "extrinsics": ext,
                "height": H, "width": W, "intrinsicMatrix": k.tolist(), "lensPosition": 0, "specHfovDeg": 72.0}

    return {"boardName": "OAK-D", "version": 7,
            "cameraData": [[0, cam(K1, D1, 1)], [1, cam(K1, D1, 2)], [2, cam(K2, D2, None)]],
            "stereoRectificationData": {"leftCameraSocket": 1, "rightCameraSocket": 2,
                                        "rectifiedRotationLeft": np.eye(3).tolist()}}


def test_an_oak_d_depthai_json_is_its_raw_rig_in_centimetres(tmp_path: Path) -> None:
    path = tmp_path / "calib.json"
    path.write_text(json.dumps(depthai_json(tuple(T * 100))))
    rig = StereoRig.from_file(path)
    want = StereoRig(K1, D1, K2, D2, R, T, size=(W, H))
    assert not rig.rectified and rig.unit == "cm" and rig.size == (W, H)
    assert rig.baseline == pytest.approx(want.baseline * 100)
    np.testing.assert_allclose(rig.rectification().P1[:, :3], want.rectification().P1[:, :3], rtol=1e-9)
    left, right = (np.random.default_rng(i).integers(0, 255, (H, W, 3), np.uint8) for i in (0, 1))
    for got, ref in zip(rig.rectify(left, right), want.rectify(left, right)):
        np.testing.assert_array_equal(got, ref)
    path.write_text(json.dumps(depthai_json((12.0, 0.4, 0.2))))       # right camera to the left
    with pytest.raises(CalibrationError, match="puts camera 2 to the LEFT"):
        StereoRig.from_file(path)
    doc = depthai_json(tuple(T * 100))
    doc["cameraData"] = doc["cameraData"][:2]
    path.write_text(json.dumps(doc))
    with pytest.raises(CalibrationError, match="no camera on socket 2"):
        StereoRig.from_file(path)


@pytest.mark.parametrize("text, message", [
    ("fx: -700\nbaseline: 0.2\n", "fx must be the positive focal length"),
    ("fx: 700\nbaseline: 0\n", "the baseline must be a positive length"),
    ("fx: 700\nbaseline: 0.2\nwidth: 640\n", "give width and height together"),
    ("fx: 700\nbaseline: 0.2\ncx: 300\n", "give the principal point's cx and cy together"),
    ("fx: '700'\nbaseline: 0.2\n", "fx must be a finite number"),
    ("fx: 700\nbaseline: 0.2\nunit: ft\n", "unknown length unit 'ft'"),
    ("baseline: 0.2\n", "unknown calibration format"),
])
def test_rectified_rig_file_errors(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "rig.yaml").write_text(text)
    with pytest.raises(CalibrationError, match=message) as e:
        StereoRig.from_file(tmp_path / "rig.yaml")
    assert "Traceback" not in str(e.value)


def test_the_cli_takes_a_rig_file_wherever_it_takes_a_calibration(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    Path("rig.yaml").write_text("fx: 80\nbaseline: 0.25\nwidth: 96\nheight: 64\n")
    img = np.random.default_rng(0).integers(0, 255, (64, 96, 3), np.uint8)
    cv2.imwrite("l.png", img)
    cv2.imwrite("r.png", np.roll(img, -2, axis=1))
    r = CliRunner().invoke(main, ["infer", "l.png", "r.png", "--random-weights", "-o", "d.png", "--calib", "rig.yaml",
                                  "--depth", "depth.npy"])
    assert r.exit_code == 0, r.output
    assert np.load("depth.npy").shape == (64, 96)
    info = json.loads(CliRunner().invoke(main, ["info", "--calib", "rig.yaml", "--json"]).output)
    assert info["rectified"] and info["focal_px"] == 80.0 and info["depth_range_m"]["far"] == pytest.approx(40.0)
    pytest.importorskip("fastapi", reason="needs the serve extra")
    from litematch_sdk.serve import load_rigs

    assert load_rigs(["rig.yaml"], None)["rig"].size == (96, 64)
