"""Raw frames of a calibrated stereo camera + its OpenCV YAML -> a clean, metric, coloured point cloud.

    python examples/camera_rig.py --left raw_l.png --right raw_r.png --calib stereo.yaml -o cloud.ply \\
        [--lr-check 1] [--min-confidence 0.3] [--speckle-size 100] [--max-depth 10] [--depth-out depth.png]
    python examples/camera_rig.py --demo demo/ --random-weights     # makes a raw pair and stereo.yaml first

The calibration is what ``cv2.stereoCalibrate`` gives (K1 D1 K2 D2 R T, image size), saved with
``cv2.FileStorage`` (or any format `StereoRig.from_file` reads). The pair is undistorted and
rectified, the network runs on the rectified views, the filters drop pixels not to trust
(occlusions by the left-right check, low confidence, speckles), and depth = f·B/(d + doffs) and
XYZ (the Q matrix) are in the calibration's unit, in the rectified left camera's frame.
``--demo DIR`` writes a procedural scene as seen by a made-up rig with distortion and a rotated
right camera (DIR/left.png, DIR/right.png, DIR/stereo.yaml) and runs on it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from litematch_sdk import StereoMatcher
from litematch_sdk.camera import StereoRig, write_opencv
from litematch_sdk.geometry.pointcloud import write_depth
from litematch_sdk.io import save_image
from litematch_sdk.runtime.matcher import BACKENDS


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--left", type=Path, help="raw left frame")
    p.add_argument("--right", type=Path, help="raw right frame")
    p.add_argument("--calib", type=Path, help="OpenCV YAML/XML (or ROS, Kalibr, KITTI, Middlebury) calibration")
    p.add_argument("--demo", type=Path, metavar="DIR",
                   help="write a synthetic raw pair and stereo.yaml to DIR and use them")
    p.add_argument("-o", "--out", type=Path, default=Path("cloud.ply"), help="output .ply")
    p.add_argument("--depth-out", type=Path, help="also write depth: .npy/.pfm (calibration unit) or .png (mm)")
    p.add_argument("--lr-check", type=float, default=1.0, help="left-right threshold in px (0: off)")
    p.add_argument("--min-confidence", type=float, help="drop pixels below this confidence (0..1)")
    p.add_argument("--speckle-size", type=int, default=100, help="drop blobs of at most this many pixels (0: off)")
    p.add_argument("--max-depth", type=float, help="drop points farther than this (calibration unit)")
    p.add_argument("--model", default="base", help="manifest name, .pt checkpoint or .onnx graph")
    p.add_argument("--backend", choices=BACKENDS, default="auto")
    p.add_argument("--random-weights", action="store_true", help="untrained model (for tests and demos)")
    args = p.parse_args()
    if args.demo is None and None in (args.left, args.right, args.calib):
        p.error("give --left, --right and --calib, or --demo DIR")
    return args


def make_demo(folder: Path) -> tuple[Path, Path, Path]:
    """A procedural scene seen through a rig with lens distortion and a slightly rotated right camera."""
    from litematch_sdk.data.synthetic import render_pair

    w, h = 320, 240
    k1 = np.array([[300.0, 0, 158.0], [0, 302.0, 121.0], [0, 0, 1]])
    k2 = np.array([[296.0, 0, 163.0], [0, 298.0, 118.0], [0, 0, 1]])
    rig = StereoRig(k1, [-0.12, 0.03, 0.001, -0.0005, 0.0], k2, [-0.10, 0.02, -0.0008, 0.0006, 0.0],
                    cv2.Rodrigues(np.array([0.01, -0.03, 0.02]))[0], [-0.12, 0.004, -0.002], size=(w, h))
    scene = render_pair(5, h, w, max_disp=48)
    raw_left, raw_right = rig.rectification().unrectify(scene.left, scene.right)
    paths = save_image(folder / "left.png", raw_left), save_image(folder / "right.png", raw_right)
    return (*paths, write_opencv(folder / "stereo.yaml", rig))


def main() -> None:
    args = parse_args()
    left, right, calib = make_demo(args.demo) if args.demo else (args.left, args.right, args.calib)
    rig = StereoRig.from_file(calib)
    matcher = StereoMatcher(args.model, backend=args.backend, random_init=args.random_weights)
    result = matcher.predict(left, right, rig=rig, lr_check=args.lr_check or None,
                             min_confidence=args.min_confidence, speckle_size=args.speckle_size or None)
    g = result.rectification
    print(f"rectified: focal {g.focal:.1f} px, baseline {g.baseline:.4g} {rig.unit}, doffs {g.doffs:.2f} px; "
          f"kept {result.valid.mean():.1%} of the pixels ({result.metadata['validity']['kept']})")
    if args.depth_out is not None:
        print(f"wrote {write_depth(args.depth_out, result.to_depth(max_depth=args.max_depth), rig.unit)}")
    cloud = result.to_points(max_depth=args.max_depth)
    z = cloud.points[:, 2]
    span = f", depth {z.min():.3g}..{z.max():.3g} {rig.unit}" if len(z) else " (no valid points)"
    print(f"wrote {cloud.save(args.out)}: {len(z)} points{span}")


if __name__ == "__main__":
    try:
        main()
    except (ValueError, OSError) as e:        # calibration, image and weights errors: one line, exit code 1
        sys.exit(f"error: {e}")
