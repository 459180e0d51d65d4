"""`litematch_sdk.geometry.ros`: a result as stereo_msgs/DisparityImage fields, checked against the result,
and copied into message-shaped objects as a ROS 2 node would (no ROS needed)."""
from __future__ import annotations

import array
import sys
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from litematch_sdk import StereoMatcher
from litematch_sdk.camera import StereoRig
from litematch_sdk.geometry.ros import DELTA_D, disparity_image, fill_message, image_array
from litematch_sdk.runtime.matcher import StereoResult

#: f = 80 px, baseline 250 mm, doffs = cx1 - cx0 = 2 px (as tests/test_pictures.py's rig).
RIG_TXT = ("cam0=[80 0 47.5; 0 80 31.5; 0 0 1]\ncam1=[80 0 49.5; 0 80 31.5; 0 0 1]\ndoffs=2\nbaseline=250\n"
           "width=96\nheight=64\nndisp=64\n")


def _result(rectification=None) -> StereoResult:
    rng = np.random.default_rng(0)
    disp = rng.uniform(1, 40, (64, 96)).astype(np.float32)
    valid = np.zeros(disp.shape, bool)
    valid[5:60, 7:90] = True
    valid[20, 30] = False
    disp[~valid] = np.nan
    meta = {"disparity_range": {"limit_px": 384.0, "scale": 0.5}}
    return StereoResult(disp, np.ones_like(disp), valid, meta, rectification=rectification)


def test_fields_from_f_and_T_match_the_result() -> None:
    res = _result()
    msg = disparity_image(res, f=700.0, T=0.12)
    assert set(msg) == {"image", "f", "T", "valid_window", "min_disparity", "max_disparity", "delta_d"}
    assert (msg["f"], msg["T"], msg["delta_d"]) == (700.0, 0.12, DELTA_D)
    assert (msg["min_disparity"], msg["max_disparity"]) == (0.0, 384.0)        # the searched range, input px
    img = msg["image"]
    assert (img["height"], img["width"], img["encoding"], img["step"]) == (64, 96, "32FC1", 96 * 4)
    assert img["is_bigendian"] == (sys.byteorder == "big") and len(img["data"]) == 64 * 96 * 4
    values = image_array(img)
    np.testing.assert_array_equal(values[res.valid], res.disparity[res.valid])
    assert (values[~res.valid] == -1.0).all() and (values[res.valid] > msg["min_disparity"]).all()
    assert msg["valid_window"] == {"x_offset": 7, "y_offset": 5, "height": 55, "width": 83, "do_rectify": False}
    z = msg["f"] * msg["T"] / np.where(values >= msg["min_disparity"], values, np.nan)      # ROS: Z = fT/d
    np.testing.assert_allclose(z, res.to_depth(700.0, 0.12), rtol=1e-6)
    nan = image_array(disparity_image(res, f=700.0, T=0.12, invalid=float("nan"), max_disparity=100)["image"])
    assert np.isnan(nan[~res.valid]).all()


def test_a_rig_gives_f_T_in_metres_and_doffs_pre_adjusts(tmp_path: Path) -> None:
    (tmp_path / "calib.txt").write_text(RIG_TXT)
    rig = StereoRig.from_file(tmp_path / "calib.txt")                         # a millimetre rig
    res = _result(rig.rectification((96, 64)))
    msg = disparity_image(res)
    assert (msg["f"], msg["T"]) == (80.0, pytest.approx(0.25))               # T in metres, not mm
    assert (msg["min_disparity"], msg["max_disparity"]) == (2.0, 386.0)       # shifted by doffs
    values = image_array(msg["image"])
    np.testing.assert_allclose(values[res.valid], res.disparity[res.valid] + 2.0)    # d = x_l - x_r - (cx_l - cx_r)
    assert (values[~res.valid] == 1.0).all()                                  # below min_disparity: invalid
    z = msg["f"] * msg["T"] / np.where(values >= msg["min_disparity"], values, np.nan)
    np.testing.assert_allclose(z, res.to_depth() / 1000, rtol=1e-5)          # to_depth is in the rig's mm


def test_errors_name_the_fix() -> None:
    res = _result()
    with pytest.raises(ValueError, match="pass f= and T=, or predict with rig="):
        disparity_image(res)
    with pytest.raises(ValueError, match="together"):
        disparity_image(res, f=700.0)
    bare = StereoResult(res.disparity, res.confidence, res.valid, {})
    with pytest.raises(ValueError, match="pass max_disparity="):
        disparity_image(bare, f=700.0, T=0.1)


class _Image:                     # the shape of rclpy's sensor_msgs.msg.Image (uint8[] is array('B'))
    def __init__(self) -> None:
        self.header = SimpleNamespace(stamp=None, frame_id="")
        self.height = self.width = self.step = self.is_bigendian = 0
        self.encoding = ""
        self.data = array.array("B")


class _DisparityImage:
    def __init__(self) -> None:
        self.header = SimpleNamespace(stamp=None, frame_id="")
        self.image = _Image()
        self.f = self.T = self.min_disparity = self.max_disparity = self.delta_d = 0.0
        self.valid_window = SimpleNamespace(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)


def test_a_predicted_result_fills_a_message_shaped_object() -> None:
    rng = np.random.default_rng(1)
    left = rng.integers(0, 255, (64, 96, 3), dtype=np.uint8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                                       # the random-weights warning
        res = StereoMatcher("base", backend="torch", random_init=True).predict(left, np.roll(left, -3, axis=1))
    fields = disparity_image(res, f=500.0, T=0.1)
    assert fields["max_disparity"] == res.metadata["disparity_range"]["limit_px"] == 192.0
    msg = fill_message(_DisparityImage(), fields)
    assert isinstance(msg.image.data, array.array) and msg.image.data.tobytes() == fields["image"]["data"]
    assert (msg.f, msg.T, msg.delta_d, msg.image.encoding, msg.valid_window.width) == (
        500.0, 0.1, DELTA_D, "32FC1", fields["valid_window"]["width"])
    np.testing.assert_array_equal(image_array(msg.image)[res.valid], res.disparity[res.valid])
