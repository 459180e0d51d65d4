"""Where the errors are on real pairs: the left border, depth edges, textureless areas, the rest.

Splits each pair's valid ground-truth pixels into four regions and prints, per method (the
models you name and OpenCV SGBM on the same pairs), each region's share of the pixels, its EPE,
its median |error| (the sub-pixel precision where matching succeeded), its Bad-1, Bad-2 and Bad-3,
and how many points of the whole pair's Bad-1 and Bad-3 it contributes:

- border: x < ground-truth disparity, pixels whose match lies left of the right image;
- edge: within 3 px of a depth discontinuity (|Sobel(GT)| > 8 px, dilated 7x7), border excluded;
- flat: the remaining pixels whose 9x9 grey-level standard deviation is below 4 (textureless);
- rest: everything else.

    litematch data middlebury --out runs/middlebury-real
    python experiments/error_regions.py --model base --root runs/middlebury-real [--scale 1.5]
"""
from __future__ import annotations

import argparse
import functools
from pathlib import Path

import cv2
import numpy as np

from litematch_sdk import StereoMatcher
from litematch_sdk.data.datasets import open_dataset
from litematch_sdk.evaluation.baselines import sgbm_disparity
from litematch_sdk.runtime.options import PredictOptions

EDGE_GRADIENT = 8.0      # px of disparity change per Sobel response: a depth discontinuity
EDGE_REACH = 7           # dilation window (px) around it
FLAT_STD = 4.0           # grey levels: below this 9x9 standard deviation a patch is textureless


def regions(left: np.ndarray, disp: np.ndarray, valid: np.ndarray) -> dict[str, np.ndarray]:
    """Boolean masks border / edge / flat / rest over the valid pixels (they partition them)."""
    g = np.where(valid, disp, 0).astype(np.float32)
    border = valid & (np.arange(g.shape[1])[None, :] < g)
    grad = np.abs(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)) + np.abs(cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3))
    near = cv2.dilate((grad > EDGE_GRADIENT).astype(np.uint8), np.ones((EDGE_REACH, EDGE_REACH), np.uint8))
    edge = valid & ~border & near.astype(bool)
    grey = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY).astype(np.float32)
    mean = cv2.blur(grey, (9, 9))
    std = np.sqrt(np.maximum(cv2.blur(grey * grey, (9, 9)) - mean * mean, 0))
    flat = valid & ~border & ~edge & (std < FLAT_STD)
    return {"border": border, "edge": edge, "flat": flat, "rest": valid & ~border & ~edge & ~flat}


def report(name: str, errors: list[np.ndarray], masks: list[dict[str, np.ndarray]]) -> None:
    total = sum(int(mask.sum()) for m in masks for mask in m.values())     # the regions partition the valid pixels
    print(name)
    for region in ("border", "edge", "flat", "rest"):
        e = np.concatenate([err[m[region]] for err, m in zip(errors, masks)])
        print(f"  {region:6s} {100 * e.size / total:5.1f} % of pixels  EPE {e.mean():6.2f}  median {np.median(e):5.2f}"
              f"  Bad-1 {100 * (e > 1).mean():5.1f} %  Bad-2 {100 * (e > 2).mean():5.1f} %"
              f"  Bad-3 {100 * (e > 3).mean():5.1f} %  -> {100 * (e > 1).sum() / total:4.1f} points of Bad-1,"
              f" {100 * (e > 3).sum() / total:4.1f} of Bad-3")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", action="append", required=True, help="manifest name or .pt (repeatable)")
    ap.add_argument("--root", type=Path, required=True, help="a Middlebury-layout folder of pairs")
    ap.add_argument("--scale", type=float, default=None, help="network size as a multiple of the pair's (models only)")
    args = ap.parse_args()
    options = PredictOptions(scale=args.scale)
    samples = list(open_dataset("middlebury", str(args.root)))
    masks = [regions(s.left, s.disp, s.valid) for s in samples]
    methods = {name: functools.partial(StereoMatcher(name, backend="torch", threads=1).predict, options=options)
               for name in args.model}
    methods["StereoSGBM"] = sgbm_disparity
    for name, predict in methods.items():
        errors = []
        for s in samples:
            out = predict(s.left, s.right)
            errors.append(np.abs(getattr(out, "disparity", out) - s.disp))
        report(name, errors, masks)


if __name__ == "__main__":
    main()
