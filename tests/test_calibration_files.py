"""Calibration files: each format written here by hand (as its own tools write it) reads back as the same rig."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from helpers import D1, D2, K1, K2, H, R, T, W  # the synthetic rig of the rectification tests
from litematch_sdk.camera import FORMATS, CalibrationError, StereoRig, write_opencv
from litematch_sdk.data.datasets import parse_calib

#: A rectified rig with a principal-point offset (doffs = 4.5 px), in mm like Middlebury.
KR1 = np.array([[700.0, 0, 300.0], [0, 700.0, 200.0], [0, 0, 1]])
KR2 = KR1 + [[0, 0, 4.5], [0, 0, 0], [0, 0, 0]]


def raw_rig() -> StereoRig:
    return StereoRig(K1, D1, K2, D2, R, T, size=(W, H))


def flat(a: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(a).ravel()]


def assert_same_rig(a: StereoRig, b: StereoRig, atol: float = 1e-9) -> None:
    for name in ("K1", "K2", "R", "T"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=atol, err_msg=name)
    for name in ("D1", "D2"):
        da, db = (np.pad(getattr(r, name), (0, 5 - getattr(r, name).size)) for r in (a, b))
        np.testing.assert_allclose(da, db, atol=atol, err_msg=name)
    assert a.size == b.size and a.unit == b.unit


def ros_camera(k: np.ndarray, d: np.ndarray, r: np.ndarray, p: np.ndarray, name: str, size=(W, H)) -> dict:
    """A camera_info dict as camera_calibration_parsers writes it."""
    return {"image_width": size[0], "image_height": size[1], "camera_name": name,
            "camera_matrix": {"rows": 3, "cols": 3, "data": flat(k)}, "distortion_model": "plumb_bob",
            "distortion_coefficients": {"rows": 1, "cols": len(d), "data": flat(d)},
            "rectification_matrix": {"rows": 3, "cols": 3, "data": flat(r)},
            "projection_matrix": {"rows": 3, "cols": 4, "data": flat(p)}}


def kalibr_doc(extra_cam2: bool = False) -> dict:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = R, T
    cam = lambda k, d: {"camera_model": "pinhole", "intrinsics": flat([k[0, 0], k[1, 1], k[0, 2], k[1, 2]]),  # noqa: E731
                        "distortion_model": "radtan", "distortion_coeffs": flat(d[:4]), "resolution": [W, H],
                        "rostopic": "/cam/image_raw"}
    doc = {"cam0": cam(K1, D1), "cam1": {**cam(K2, D2), "T_cn_cnm1": pose.tolist()}}
    if extra_cam2:                      # cam2 sits 0.1 further right of cam1, same orientation
        step = np.eye(4)
        step[0, 3] = -0.1
        doc["cam2"] = {**cam(K2, D2), "T_cn_cnm1": step.tolist()}
    return doc


def kitti_text(f: float = 721.5377, cx: float = 609.5593, cy: float = 172.854, b: float = 0.5327) -> str:
    """calib_cam_to_cam.txt with cameras 00..03; camera 02 at +0.06 m, 03 at 0.06 - b."""
    lines = ["calib_time: 09-Jan-2012 13:57:47", "corner_dist: 9.950000e-02"]
    for i, tx in enumerate((0.0, -0.54, 0.06, 0.06 - b)):
        p = np.array([[f, 0, cx, f * tx], [0, f, cy, 0], [0, 0, 1, 0]])
        lines += [f"S_0{i}: 1.392000e+03 5.120000e+02", f"K_0{i}: " + " ".join(f"{v:e}" for v in flat(K1)),
                  f"D_0{i}: -3.7e-01 2.0e-01 1.9e-03 1.4e-03 -7.2e-02", f"S_rect_0{i}: 1.242000e+03 3.750000e+02",
                  f"P_rect_0{i}: " + " ".join(f"{v:.12e}" for v in flat(p))]
    return "\n".join(lines) + "\n"


def middlebury_text(doffs: float = 4.5, baseline: float = 193.001) -> str:
    cam = lambda k: f"[{k[0, 0]} 0 {k[0, 2]}; 0 {k[1, 1]} {k[1, 2]}; 0 0 1]"   # noqa: E731
    return (f"cam0={cam(KR1)}\ncam1={cam(KR2)}\ndoffs={doffs}\nbaseline={baseline}\nwidth=640\nheight=400\n"
            "ndisp=180\nvmin=23\nvmax=150\n")


# --------------------------------------------------------------------------- round trips

@pytest.mark.parametrize("suffix", [".yaml", ".xml", ".json"])
def test_opencv_file_round_trip(tmp_path: Path, suffix: str) -> None:
    rig = raw_rig()
    path = write_opencv(tmp_path / f"stereo{suffix}", rig, rig.rectification())
    back = StereoRig.from_file(path)
    assert_same_rig(back, rig)
    assert back.saved is not None                     # the saved rectification is used, not recomputed
    np.testing.assert_allclose(back.rectification().Q, rig.rectification().Q, rtol=1e-12)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"stereo{suffix}"]


def test_opencv_stereo_calib_sample_files_with_other_key_names(tmp_path: Path) -> None:
    """OpenCV's stereo_calib sample writes intrinsics.yml (M1 D1 M2 D2) and extrinsics.yml (R T ...), no size."""
    fs = cv2.FileStorage(str(tmp_path / "intrinsics.yml"), cv2.FILE_STORAGE_WRITE)
    for name, value in (("M1", K1), ("D1", D1.reshape(1, -1)), ("M2", K2), ("D2", D2.reshape(1, -1))):
        fs.write(name, value)
    fs.release()
    fs = cv2.FileStorage(str(tmp_path / "extrinsics.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("R", R)
    fs.write("T", T.reshape(3, 1))
    fs.release()
    rig = StereoRig.from_file(tmp_path / "intrinsics.yml", tmp_path / "extrinsics.yml", unit="mm")
    assert rig.size is None and rig.unit == "mm"
    np.testing.assert_allclose(rig.K1, K1)
    np.testing.assert_allclose(rig.T, T)
    with pytest.raises(CalibrationError, match="does not give the image size"):
        rig.rectification()
    np.testing.assert_allclose(rig.rectification((W, H)).Q, raw_rig().rectification().Q, rtol=1e-12)


def test_ros_camera_info_pair_round_trip(tmp_path: Path) -> None:
    rig = raw_rig()
    g = rig.rectification()
    for side, cam in (("left", ros_camera(K1, D1, g.R1, g.P1, "left")),
                      ("right", ros_camera(K2, D2, g.R2, g.P2, "right"))):
        (tmp_path / f"{side}.yaml").write_text(yaml.safe_dump(cam))
    back = StereoRig.from_file(tmp_path / "left.yaml", tmp_path / "right.yaml")
    assert_same_rig(back, rig)
    np.testing.assert_allclose(back.rectification().P2, g.P2, rtol=1e-12)
    (tmp_path / "both.yaml").write_text(yaml.safe_dump({"left": ros_camera(K1, D1, g.R1, g.P1, "l"),
                                                        "right": ros_camera(K2, D2, g.R2, g.P2, "r")}))
    assert_same_rig(StereoRig.from_file(tmp_path / "both.yaml"), rig)


def test_ros_camera_info_of_rectified_cameras_is_a_rectified_rig(tmp_path: Path) -> None:
    p1 = np.hstack([KR1, np.zeros((3, 1))])
    p2 = np.hstack([KR2, [[-700.0 * 0.2], [0], [0]]])
    doc = {"left": ros_camera(KR1, np.zeros(5), np.eye(3), p1, "l", (640, 400)),
           "right": ros_camera(KR2, np.zeros(5), np.eye(3), p2, "r", (640, 400))}
    (tmp_path / "rect.yaml").write_text(yaml.safe_dump(doc))
    rig = StereoRig.from_file(tmp_path / "rect.yaml")
    g = rig.rectification()
    assert rig.rectified and not g.needs_remap
    assert (g.focal, g.baseline, g.doffs) == pytest.approx((700.0, 0.2, 4.5))


def test_kalibr_camchain_round_trip_and_chained_cameras(tmp_path: Path) -> None:
    (tmp_path / "camchain.yaml").write_text(yaml.safe_dump(kalibr_doc(extra_cam2=True)))
    rig = StereoRig.from_file(tmp_path / "camchain.yaml")
    want = StereoRig(K1, D1[:4], K2, D2[:4], R, T, size=(W, H))
    assert_same_rig(rig, want)
    far = StereoRig.from_file(tmp_path / "camchain.yaml", cameras=("cam0", "cam2"))
    np.testing.assert_allclose(far.R, R, atol=1e-12)
    np.testing.assert_allclose(far.T, T + [-0.1, 0, 0], atol=1e-12)


def test_kitti_cam_to_cam_gives_the_rectified_colour_pair(tmp_path: Path) -> None:
    (tmp_path / "calib_cam_to_cam.txt").write_text(kitti_text())
    rig = StereoRig.from_file(tmp_path / "calib_cam_to_cam.txt")
    g = rig.rectification()
    assert rig.rectified and rig.size == (1242, 375) and rig.unit == "m"
    assert (g.focal, g.baseline, g.doffs, g.cx, g.cy) == pytest.approx((721.5377, 0.5327, 0.0, 609.5593, 172.854))
    grey = StereoRig.from_file(tmp_path / "calib_cam_to_cam.txt", cameras=("00", "01"))
    assert grey.rectification().baseline == pytest.approx(0.54)


def test_middlebury_calib_txt_keeps_doffs_and_millimetres(tmp_path: Path) -> None:
    (tmp_path / "calib.txt").write_text(middlebury_text())
    rig = StereoRig.from_file(tmp_path / "calib.txt")
    g = rig.rectification()
    assert rig.rectified and rig.unit == "mm" and rig.size == (640, 400)
    assert (g.focal, g.baseline, g.doffs) == pytest.approx((700.0, 193.001, 4.5))
    # the dataset reader parses the same file through the same function
    assert parse_calib(tmp_path / "calib.txt")["doffs"] == 4.5


def test_every_format_of_one_rectified_rig_gives_one_geometry(tmp_path: Path) -> None:
    """Middlebury, ROS and OpenCV descriptions of one rectified rig agree on focal, baseline, doffs and Q."""
    (tmp_path / "calib.txt").write_text(middlebury_text(baseline=200.0))
    mb = StereoRig.from_file(tmp_path / "calib.txt")
    write_opencv(tmp_path / "rig.yaml", mb)
    p1, p2 = mb.rectification().P1, mb.rectification().P2
    cameras = {"left": ros_camera(KR1, np.zeros(5), np.eye(3), p1, "l", (640, 400)),
               "right": ros_camera(KR2, np.zeros(5), np.eye(3), p2, "r", (640, 400))}
    (tmp_path / "ros.yaml").write_text(yaml.safe_dump(cameras))
    rigs = [StereoRig.from_file(tmp_path / n) for n in ("calib.txt", "ros.yaml", "rig.yaml")]
    assert all(r.rectified for r in rigs)
    for r in rigs[1:]:
        np.testing.assert_allclose(r.rectification().Q, rigs[0].rectification().Q, rtol=1e-12)
    g = rigs[2].rectification()
    assert (g.focal, g.baseline, g.doffs) == pytest.approx((700.0, 200.0, 4.5))


# --------------------------------------------------------------------------- errors

def test_missing_keys_name_the_file_the_key_and_the_formats(tmp_path: Path) -> None:
    fs = cv2.FileStorage(str(tmp_path / "partial.yaml"), cv2.FILE_STORAGE_WRITE)
    for name, value in (("K1", K1), ("D1", D1), ("K2", K2), ("D2", D2), ("R", R)):
        fs.write(name, value)
    fs.release()
    with pytest.raises(CalibrationError) as e:
        StereoRig.from_file(tmp_path / "partial.yaml")
    msg = str(e.value)
    assert str(tmp_path / "partial.yaml") in msg and "no 'T'" in msg and FORMATS in msg

    cam = ros_camera(K1, D1, np.eye(3), np.hstack([K1, np.zeros((3, 1))]), "l")
    del cam["projection_matrix"]
    (tmp_path / "l.yaml").write_text(yaml.safe_dump(cam))
    (tmp_path / "r.yaml").write_text(yaml.safe_dump(cam))
    with pytest.raises(CalibrationError, match=r"l\.yaml: this ROS camera_info calibration has no 'projection_matrix'"):
        StereoRig.from_file(tmp_path / "l.yaml", tmp_path / "r.yaml")

    (tmp_path / "calib.txt").write_text("cam0=[700 0 300; 0 700 200; 0 0 1]\ncam1=[700 0 300; 0 700 200; 0 0 1]\n")
    with pytest.raises(CalibrationError, match=r"calib\.txt: this Middlebury/ETH3D calibration has no 'baseline'"):
        StereoRig.from_file(tmp_path / "calib.txt")

    (tmp_path / "kitti.txt").write_text(kitti_text().replace("P_rect_03", "P_rect_9"))
    with pytest.raises(CalibrationError, match="no 'P_rect_03'"):
        StereoRig.from_file(tmp_path / "kitti.txt")

    doc = kalibr_doc()
    del doc["cam1"]["T_cn_cnm1"]
    (tmp_path / "camchain.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match="no 'cam1.T_cn_cnm1'"):
        StereoRig.from_file(tmp_path / "camchain.yaml")


def test_non_positive_focal_length_is_refused(tmp_path: Path) -> None:
    (tmp_path / "calib.txt").write_text(middlebury_text().replace("cam0=[700.0", "cam0=[-700.0"))
    with pytest.raises(CalibrationError,
                       match=r"calib\.txt: K1 has focal lengths fx=-700, fy=700; both must be positive"):
        StereoRig.from_file(tmp_path / "calib.txt")


def test_mismatched_image_sizes_are_refused(tmp_path: Path) -> None:
    g = raw_rig().rectification()
    (tmp_path / "l.yaml").write_text(yaml.safe_dump(ros_camera(K1, D1, g.R1, g.P1, "l")))
    (tmp_path / "r.yaml").write_text(yaml.safe_dump(ros_camera(K2, D2, g.R2, g.P2, "r", size=(640, 480))))
    with pytest.raises(CalibrationError, match=r"mismatched image size: .*l\.yaml is 320x240 but .*r\.yaml is 640x480"):
        StereoRig.from_file(tmp_path / "l.yaml", tmp_path / "r.yaml")
    doc = kalibr_doc()
    doc["cam1"]["resolution"] = [640, 480]
    (tmp_path / "camchain.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match="mismatched image size"):
        StereoRig.from_file(tmp_path / "camchain.yaml")


def test_inconsistent_or_unknown_files_are_refused(tmp_path: Path) -> None:
    (tmp_path / "calib.txt").write_text(middlebury_text(doffs=9.0))
    with pytest.raises(CalibrationError, match="doffs=9.0 but cam1 cx - cam0 cx = 4.5"):
        StereoRig.from_file(tmp_path / "calib.txt")
    rig, wider = raw_rig(), StereoRig(K1, D1, K2, D2, R, T * 2, size=(W, H))
    path = write_opencv(tmp_path / "stereo.yaml", rig, rig.rectification())
    other = write_opencv(tmp_path / "other.yaml", wider, wider.rectification())
    path.write_text(path.read_text().split("Q: ")[0] + "Q: " + other.read_text().split("Q: ")[1])   # Q of another rig
    with pytest.raises(CalibrationError, match="does not match the saved P1 and P2"):
        StereoRig.from_file(path)
    (tmp_path / "notes.yaml").write_text("camera: {name: left}\n")
    with pytest.raises(CalibrationError, match="unknown calibration format; litematch reads OpenCV"):
        StereoRig.from_file(tmp_path / "notes.yaml")
    with pytest.raises(CalibrationError, match="calibration file not found"):
        StereoRig.from_file(tmp_path / "missing.yaml")
    doc = kalibr_doc()
    doc["cam0"]["distortion_model"] = "equidistant"
    (tmp_path / "fisheye.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match="distortion_model 'equidistant'; litematch reads radtan"):
        StereoRig.from_file(tmp_path / "fisheye.yaml")


def saved_file(path: Path, **override: np.ndarray) -> Path:
    """An OpenCV file of the raw rig with its saved rectification, some matrices replaced."""
    rig = raw_rig()
    g = rig.rectification()
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for name, value in (("K1", K1), ("D1", D1), ("K2", K2), ("D2", D2), ("R", R), ("T", T),
                        ("R1", g.R1), ("R2", g.R2), ("P1", g.P1), ("P2", g.P2)):
        fs.write(name, np.asarray(override.get(name, value), np.float64))
    fs.write("image_width", W)
    fs.write("image_height", H)
    fs.release()
    return path


def test_saved_rectifications_are_checked(tmp_path: Path) -> None:
    """NaN in P1 gave an all-black image and "focal nan px"; 5·I passed as R1."""
    g = raw_rig().rectification()
    p1 = g.P1.copy()
    p1[0, 0] = np.nan
    with pytest.raises(CalibrationError, match=r"nan\.yaml: P1 has NaN or infinite values"):
        StereoRig.from_file(saved_file(tmp_path / "nan.yaml", P1=p1))
    with pytest.raises(CalibrationError, match=r"scaled\.yaml: R1 is not a rotation matrix"):
        StereoRig.from_file(saved_file(tmp_path / "scaled.yaml", R1=5 * np.eye(3)))
    with pytest.raises(CalibrationError, match=r"mirror\.yaml: R2 is not a rotation matrix"):
        StereoRig.from_file(saved_file(tmp_path / "mirror.yaml", R2=np.diag([1.0, 1.0, -1.0])))
    p2 = g.P2.copy()
    p2[1, 1] = 0.0
    with pytest.raises(CalibrationError, match=r"flat\.yaml: P2 has focal lengths fx=.*, fy=0"):
        StereoRig.from_file(saved_file(tmp_path / "flat.yaml", P2=p2))
    p1 = g.P1.copy()
    p1[2] = (0, 0, 2, 0)
    with pytest.raises(CalibrationError, match=r"row\.yaml: P1's last row is \[0.0, 0.0, 2.0, 0.0\]"):
        StereoRig.from_file(saved_file(tmp_path / "row.yaml", P1=p1))
    with pytest.raises(CalibrationError, match="R1 is not a rotation matrix"):   # in memory too
        StereoRig(K1, D1, K2, D2, R, T, size=(W, H), saved={"R1": 5 * np.eye(3), "R2": g.R2, "P1": g.P1, "P2": g.P2})


def test_rotations_written_with_four_decimals_are_accepted(tmp_path: Path) -> None:
    """A 1.5° rotation rounded to 4 decimals (as ROS and many tools print it) is off orthonormal by ~1e-4."""
    r4 = np.round(cv2.Rodrigues(np.array([0.0, np.radians(1.5), 0.0]))[0], 4)
    assert np.abs(r4 @ r4.T - np.eye(3)).max() > 1e-6
    g = raw_rig().rectification()
    rig = StereoRig.from_file(saved_file(tmp_path / "rounded.yaml", R=r4, R1=np.round(g.R1, 4), R2=np.round(g.R2, 4)))
    np.testing.assert_allclose(rig.R, r4)
    assert rig.rectification().focal == pytest.approx(g.focal)


def alias_bomb(levels: int = 9) -> str:
    """YAML whose `levels` lines of 9 aliases each expand to 9**levels items (~1 KB of text)."""
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


def test_yaml_aliases_are_refused(tmp_path: Path) -> None:
    """Calibration files need no anchors or aliases; a 1 KB alias bomb took 63 s and 3 GB (ROS) or > 120 s (Kalibr)."""
    cam = ros_camera(K1, D1, np.eye(3), np.hstack([K1, np.zeros((3, 1))]), "l")
    text = yaml.safe_dump(cam)
    (tmp_path / "l.yaml").write_text(alias_bomb(3) + text.replace("camera_matrix:\n", "camera_matrix: *a2\nx:\n"))
    (tmp_path / "r.yaml").write_text(text)
    with pytest.raises(CalibrationError, match=r"l\.yaml: line 2 uses a YAML alias \(\*a0\); YAML aliases are refused"):
        StereoRig.from_file(tmp_path / "l.yaml", tmp_path / "r.yaml")
    (tmp_path / "r2.yaml").write_text(text + "copy: &cam {a: 1}\nother: *cam\n")
    with pytest.raises(CalibrationError, match=r"r2\.yaml.*YAML aliases"):     # the right camera's file too
        StereoRig.from_file(tmp_path / "r.yaml", tmp_path / "r2.yaml")


def test_alias_bombs_cost_nothing(tmp_path: Path) -> None:
    """The real bombs, in a child process under a timeout so a regression cannot hang the suite."""
    import subprocess
    import sys

    cam = ros_camera(K1, D1, np.eye(3), np.hstack([K1, np.zeros((3, 1))]), "l")
    ros = yaml.safe_dump({"left": {**cam, "camera_matrix": "BOMB"}, "right": cam})
    (tmp_path / "ros.yaml").write_text(alias_bomb() + ros.replace("BOMB", "{rows: 3, cols: 3, data: *a8}"))
    doc = kalibr_doc()
    doc["cam0"]["intrinsics"] = "BOMB"
    (tmp_path / "camchain.yaml").write_text(alias_bomb() + yaml.safe_dump(doc).replace("BOMB", "*a8"))
    code = ("import sys\nfrom litematch_sdk.camera import CalibrationError, StereoRig\nfor p in sys.argv[1:]:\n"
            "    try:\n        StereoRig.from_file(p)\n    except CalibrationError as e:\n        print(e)\n")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "ros.yaml"), str(tmp_path / "camchain.yaml")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.count("YAML aliases") == 2, (out.stdout, out.stderr[-2000:])


def test_malformed_files_get_clear_errors_not_tracebacks(tmp_path: Path) -> None:
    rig = raw_rig()
    text = write_opencv(tmp_path / "s.json", rig, rig.rectification()).read_text()
    (tmp_path / "truncated.json").write_text(text[:200])
    xml = write_opencv(tmp_path / "s.xml", rig, rig.rectification()).read_text()
    (tmp_path / "doctype.xml").write_text(xml.replace("<opencv_storage>", '<!DOCTYPE s [<!ENTITY a "b">]>\n'
                                                      "<opencv_storage>", 1))
    doc = kalibr_doc()
    doc["cam1"] = None
    (tmp_path / "null.yaml").write_text(yaml.safe_dump(doc))
    (tmp_path / "calib.txt").write_text("cam0=5\ncam1=[700 0 300; 0 700 200; 0 0 1]\nbaseline=100\n")
    (tmp_path / "ros.yaml").write_text(yaml.safe_dump({"left": ros_camera(K1, D1, np.eye(3), np.eye(3, 4), "l")
                                                       | {"image_width": "wide"},
                                                       "right": ros_camera(K1, D1, np.eye(3), np.eye(3, 4), "r")}))
    cases = {"truncated.json": "OpenCV cannot parse", "doctype.xml": "OpenCV cannot parse",
             "null.yaml": "cam1 must be a mapping", "calib.txt": "cam0 must be a 3x3 matrix", "ros.yaml": "malformed"}
    for name, words in cases.items():
        with pytest.raises(CalibrationError, match=words) as e:
            StereoRig.from_file(tmp_path / name)
        assert str(tmp_path / name) in str(e.value), str(e.value)
        assert e.value.__cause__ is None or isinstance(e.value.__cause__, CalibrationError)


def test_a_vanishing_baseline_is_refused(tmp_path: Path) -> None:
    """1e-300 mm read as a baseline of 0.0 and a Q of 1e300: depth meaningless."""
    (tmp_path / "calib.txt").write_text(middlebury_text(baseline=1e-300))
    with pytest.raises(CalibrationError, match=r"calib\.txt: the baseline is 1e-300 mm, under one micrometre"):
        StereoRig.from_file(tmp_path / "calib.txt")
    (tmp_path / "calib.txt").write_text(middlebury_text(baseline=0.5))          # half a millimetre still reads
    assert StereoRig.from_file(tmp_path / "calib.txt").baseline == pytest.approx(0.5)
