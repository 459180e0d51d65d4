"""StereoRig rectification and metric geometry against a synthetic rig with known K, D, R, T.

A rectified procedural pair with exact disparity is "unrectified" into two raw, distorted,
rotated views with OpenCV (cv2.undistortPoints gives each raw pixel's rectified position);
rectifying the raw pair with the rig must restore horizontal epipolar lines, and depth / XYZ of
the rectified ground truth must match triangulation through P1 and P2.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from helpers import D1, D2, K1, K2, H, R, T, W  # the synthetic rig
from litematch_sdk.camera import CalibrationError, StereoRig
from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.geometry.pointcloud import disparity_to_depth, disparity_to_points, disparity_to_xyz

#: Iterative undistortion run to convergence (OpenCV's default stops after 5 steps).
CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


@pytest.fixture(scope="module")
def rig() -> StereoRig:
    return StereoRig(K1, D1, K2, D2, R, T, size=(W, H))


@pytest.fixture(scope="module")
def scene(rig: StereoRig) -> dict[str, np.ndarray]:
    """The rectified ground-truth pair and the raw pair the rig would have captured."""
    s = render_pair(5, H, W, max_disp=48, photometric=False)
    raws = rig.rectification().unrectify(s.left, s.right)
    return {"left": s.left, "right": s.right, "disp": s.disp, "raw_left": raws[0], "raw_right": raws[1]}


def _row_offsets(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """|y_right - y_left| of corners tracked (sub-pixel LK, forward-backward checked) left -> right."""
    gl, gr = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (left, right))
    pts = cv2.goodFeaturesToTrack(gl, 500, 0.005, 5)
    lk = {"winSize": (15, 15), "maxLevel": 3,
          "criteria": (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-4)}
    fwd, ok1, _ = cv2.calcOpticalFlowPyrLK(gl, gr, pts, None, **lk)
    back, ok2, _ = cv2.calcOpticalFlowPyrLK(gr, gl, fwd, None, **lk)
    good = (ok1[:, 0] == 1) & (ok2[:, 0] == 1) & (np.linalg.norm(back - pts, axis=2)[:, 0] < 0.1)
    assert good.sum() >= 50, "too few reliable tracks for a meaningful check"
    return np.abs(fwd[good, 0, 1] - pts[good, 0, 1])


def test_rectification_matches_opencv_stereo_rectify(rig: StereoRig) -> None:
    g = rig.rectification()
    r1, r2, p1, p2, q, *_ = cv2.stereoRectify(K1, D1, K2, D2, (W, H), R, T.reshape(3, 1),
                                              flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    for mine, ref in ((g.R1, r1), (g.R2, r2), (g.P1, p1), (g.P2, p2), (g.Q, q)):
        np.testing.assert_allclose(mine, ref, rtol=1e-12, atol=1e-12)
    assert g.doffs == 0.0 and g.baseline == pytest.approx(np.linalg.norm(T), rel=1e-9)


def test_rectification_and_maps_are_computed_once(rig: StereoRig) -> None:
    g = rig.rectification()
    assert rig.rectification((W, H)) is g and g.maps is g.maps
    assert rig.rectification(alpha=1.0) is not g                # another alpha is another geometry


def test_rectifying_the_raw_pair_makes_epipolar_lines_horizontal(rig: StereoRig, scene: dict) -> None:
    raw_dy = _row_offsets(scene["raw_left"], scene["raw_right"])
    left, right = rig.rectify(scene["raw_left"], scene["raw_right"])
    assert left.dtype == np.uint8 and left.shape == scene["raw_left"].shape
    dy = _row_offsets(left, right)
    assert np.mean(raw_dy < 0.5) < 0.1                          # the raw pair is far from rectified
    assert np.median(dy) < 0.1 and np.mean(dy < 0.5) > 0.9      # the rest are LK tracks gone astray
    inner = (slice(30, -30), slice(40, -40))                    # the rectified pair is the ground truth again
    assert np.median(np.abs(left[inner].astype(float) - scene["left"][inner])) < 3


def test_raw_projections_of_the_ground_truth_rectify_onto_one_row(rig: StereoRig, scene: dict) -> None:
    """Exact, point by point: rectified GT (x, y, d) -> 3-D -> both raw cameras -> rectified again."""
    g = rig.rectification()
    rng = np.random.default_rng(0)
    y, x = rng.integers(20, H - 20, 200), rng.integers(60, W - 20, 200)
    d = scene["disp"][y, x].astype(np.float64)
    hom = cv2.triangulatePoints(g.P1, g.P2, np.stack([x, y]).astype(float), np.stack([x - d, y]).astype(float))
    x_rect = (hom[:3] / hom[3]).T                               # in the rectified left frame
    x_cam1 = x_rect @ g.R1                                      # R1ᵀ X: back to camera 1's frame
    uv1, _ = cv2.projectPoints(x_cam1, np.zeros(3), np.zeros(3), K1, D1)
    uv2, _ = cv2.projectPoints(x_cam1, cv2.Rodrigues(R)[0], T, K2, D2)
    back1 = cv2.undistortPoints(uv1, K1, D1, R=g.R1, P=g.P1, criteria=CRITERIA)[:, 0]
    back2 = cv2.undistortPoints(uv2, K2, D2, R=g.R2, P=g.P2, criteria=CRITERIA)[:, 0]
    np.testing.assert_allclose(back1[:, 1], back2[:, 1], atol=1e-4)         # one epipolar row
    np.testing.assert_allclose(back1[:, 0] - back2[:, 0], d, atol=1e-4)     # the disparity comes back


def test_depth_and_xyz_of_the_ground_truth_match_triangulation(rig: StereoRig, scene: dict) -> None:
    g = rig.rectification()
    disp = scene["disp"]
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    hom = cv2.triangulatePoints(g.P1, g.P2, np.stack([u.ravel(), v.ravel()]),
                                np.stack([u.ravel() - disp.ravel(), v.ravel()]))
    truth = (hom[:3] / hom[3]).T.reshape(H, W, 3)
    depth = disparity_to_depth(disp, g.focal, g.baseline, g.doffs)
    np.testing.assert_allclose(depth, truth[..., 2], rtol=1e-4)
    xyz = disparity_to_xyz(disp, g.Q)
    np.testing.assert_allclose(xyz, truth, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(xyz, cv2.reprojectImageTo3D(disp, g.Q), rtol=1e-5, atol=1e-6)


def test_depth_honours_doffs_on_an_already_rectified_rig() -> None:
    """Middlebury-style: cx differs between the cameras by doffs; Z = f B / (d + doffs)."""
    k1 = np.array([[995.0, 0, 311.2], [0, 995.0, 254.9], [0, 0, 1]])
    k2 = k1 + [[0, 0, 31.086], [0, 0, 0], [0, 0, 0]]
    rig = StereoRig(k1, [], k2, [], np.eye(3), [-193.0, 0, 0], size=(640, 480), unit="mm", rectified=True)
    g = rig.rectification()
    assert g.doffs == pytest.approx(31.086) and not g.needs_remap
    left = np.zeros((480, 640, 3), np.uint8)
    out = rig.rectify(left, left)
    assert out[0] is left                                       # already rectified: nothing is resampled
    x, y = np.array([[100.0, 400.0]]), np.array([[50.0, 300.0]])
    d = np.array([[20.0, 45.5]])
    hom = cv2.triangulatePoints(g.P1, g.P2, np.vstack([x, y]), np.vstack([x - d, y]))
    z_true = hom[2] / hom[3]
    np.testing.assert_allclose(disparity_to_depth(d, g.focal, g.baseline, g.doffs)[0], z_true, rtol=1e-6)
    np.testing.assert_allclose(z_true, 995.0 * 193.0 / (d[0] + 31.086), rtol=1e-9)


def test_points_keep_valid_pixels_in_the_depth_range() -> None:
    q = np.array([[1, 0, 0, -1.0], [0, 1, 0, -1.0], [0, 0, 0, 10.0], [0, 0, 0.5, 0.0]])   # f=10, B=2, cx=cy=1
    disp = np.array([[10.0, 5.0, 0.0], [2.0, np.nan, 4.0]], np.float32)
    valid = np.array([[True, True, True], [False, True, True]])
    points, mask = disparity_to_points(disp, q, valid=valid, max_depth=4.5)
    np.testing.assert_array_equal(mask, [[True, True, False], [False, False, False]])
    # (u, v, d) = (0, 0, 10): Z = 20/10 = 2, X = (0-1) Z/10, Y likewise; (1, 0, 5): Z = 4
    np.testing.assert_allclose(points, [[-0.2, -0.2, 2.0], [0.0, -0.4, 4.0]], atol=1e-6)


@pytest.mark.parametrize("kw, match", [
    ({"K1": np.diag([0.0, 300.0, 1.0])}, "K1 has focal lengths fx=0"),
    ({"K2": np.array([[300.0, 0, 10], [0, 300, 10], [1, 0, 1]])}, "not an intrinsic matrix"),
    ({"D1": np.zeros(3)}, "D1 has 3 coefficients"),
    ({"R": np.diag([1.0, 1.0, -1.0])}, "R is not a rotation"),
    ({"T": np.array([0.12, 0.0, 0.0])}, "swap the left and right"),
    ({"T": np.array([0.0, -0.12, 0.0])}, "not a horizontal baseline"),
    ({"size": (0, 240)}, "image size must be"),
    ({"unit": "inch"}, "unknown length unit"),
])
def test_impossible_rigs_are_refused(kw: dict, match: str) -> None:
    args = {"K1": K1, "D1": D1, "K2": K2, "D2": D2, "R": R, "T": T, "size": (W, H)} | kw
    with pytest.raises(CalibrationError, match=match):
        StereoRig(**args)


def test_frames_of_another_size_are_refused(rig: StereoRig) -> None:
    img = np.zeros((H // 2, W // 2, 3), np.uint8)
    with pytest.raises(CalibrationError, match=r"images are 160x120 .* calibration .* is for 320x240"):
        rig.rectify(img, img)
