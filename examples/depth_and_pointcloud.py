"""Disparity -> metric depth -> a PLY point cloud coloured by the left image.

    python examples/depth_and_pointcloud.py --fx 720 --baseline 0.12 -o cloud.ply [--max-depth 40] [--ascii]

depth = fx * baseline / disparity (metres for a baseline in metres). --fx/--fy/--cx/--cy are
the rectified left camera's intrinsics in pixels; fy defaults to fx and the principal point to
the image centre ((W-1)/2, (H-1)/2). Points are in the left camera frame (x right, y down,
z forward); invalid pixels and points beyond --max-depth are skipped.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from litematch_sdk import StereoMatcher
from litematch_sdk.geometry.pointcloud import depth_to_points, write_ply
from litematch_sdk.io import load_image, write_pfm
from litematch_sdk.runtime.matcher import BACKENDS

DATA = Path(__file__).parent / "data"


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fx", type=float, required=True, help="focal length in pixels")
    p.add_argument("--baseline", type=float, required=True, help="distance between the cameras in metres")
    p.add_argument("--fy", type=float, help="vertical focal length in pixels (default: fx)")
    p.add_argument("--cx", type=float, help="principal point x in pixels (default: image centre)")
    p.add_argument("--cy", type=float, help="principal point y in pixels (default: image centre)")
    p.add_argument("--max-depth", type=float, help="skip points farther than this many metres")
    p.add_argument("--left", type=Path, default=DATA / "left.png")
    p.add_argument("--right", type=Path, default=DATA / "right.png")
    p.add_argument("-o", "--out", type=Path, default=Path("cloud.ply"), help="output .ply")
    p.add_argument("--depth-out", type=Path, help="also save the depth map (metres, NaN = invalid) as .pfm")
    p.add_argument("--ascii", action="store_true", help="write an ASCII PLY instead of binary little-endian")
    p.add_argument("--model", default="base", help="manifest name, .pt checkpoint or .onnx graph")
    p.add_argument("--backend", choices=BACKENDS, default="auto")
    p.add_argument("--random-weights", action="store_true", help="untrained model (for tests and demos)")
    args = p.parse_args()
    if not (args.fx > 0 and args.baseline > 0):
        p.error(f"--fx and --baseline must be > 0 (pixels, metres), got {args.fx} and {args.baseline}")
    return args


def main() -> None:
    args = parse_args()
    left = load_image(args.left)
    h, w = left.shape[:2]
    matcher = StereoMatcher(args.model, backend=args.backend, random_init=args.random_weights)
    depth = matcher.predict(left, args.right).to_depth(args.fx, args.baseline)
    if args.depth_out is not None:
        print(f"wrote {write_pfm(args.depth_out, depth)}")
    fy = args.fx if args.fy is None else args.fy
    cx = (w - 1) / 2 if args.cx is None else args.cx
    cy = (h - 1) / 2 if args.cy is None else args.cy
    points, mask = depth_to_points(depth, args.fx, fy, cx, cy, max_depth=args.max_depth)
    path = write_ply(args.out, points, left[mask].round().astype("uint8"), binary=not args.ascii)
    z = points[:, 2]
    span = f", depth {z.min():.2f}..{z.max():.2f} m" if len(z) else " (no valid depth: check --max-depth)"
    print(f"wrote {path}: {len(points)} of {h * w} pixels{span}")


if __name__ == "__main__":
    try:
        main()
    except (ValueError, OSError) as e:        # the SDK's input and weights errors: one line, exit code 1
        sys.exit(f"error: {e}")
