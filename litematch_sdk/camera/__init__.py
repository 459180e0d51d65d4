"""Stereo cameras: calibration files, rectification and the rectified geometry.

    rig = StereoRig.from_file("stereo.yaml")          # OpenCV, ROS, Kalibr, KITTI, Middlebury/ETH3D
    left_r, right_r = rig.rectify(left, right)        # maps computed once per size, then cached
    geo = rig.rectification((width, height))         # focal, baseline, doffs, Q, P1, P2
"""
from .formats import FORMATS, read_rig, write_opencv
from .rig import CalibrationError, Rectification, StereoRig

__all__ = ["FORMATS", "CalibrationError", "Rectification", "StereoRig", "read_rig", "write_opencv"]
