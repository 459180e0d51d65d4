"""A before/after panel of two checkpoints on the bundled sample and the real Middlebury pair.

    python scripts/before_after_panel.py --before runs/panel/v0 --after base \\
        --real runs/middlebury-real/Motorcycle-quarter --out docs/training/before_after.png

--before / --after: a model the matcher loads (manifest name, .pt, .onnx), or a folder holding
`sample.npy` and `real.npy` disparities saved earlier (for a checkpoint whose shapes today's model no
longer has: run it with the SDK version it was trained with and `np.save` its disparity). One row
per pair: left image, ground truth, before, after, StereoSGBM, all in one colour range per row
(the ground truth's), each titled with its EPE over the valid ground-truth pixels.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from litematch_sdk.evaluation.baselines import sgbm_disparity
from litematch_sdk.io import load_image, read_pfm, save_image
from litematch_sdk.runtime.viz import apply_range, color_range, panel, with_colorbar

SAMPLE = Path(__file__).resolve().parents[1] / "examples" / "data"
MAX_WIDTH = 2000            # px of the saved figure


def disparity(spec: str, key: str, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    folder = Path(spec)
    if folder.is_dir():
        return np.load(folder / f"{key}.npy")
    from litematch_sdk import StereoMatcher

    return StereoMatcher(spec, backend="torch").predict(left, right).disparity


def row(name: str, left: np.ndarray, right: np.ndarray, gt: np.ndarray, args) -> list[tuple[str, np.ndarray]]:
    valid = np.isfinite(gt) & (gt > 0)
    rng = color_range(gt, valid)
    maps = {"before": disparity(args.before, name, left, right), "after": disparity(args.after, name, left, right),
            "StereoSGBM": sgbm_disparity(left, right)}
    tiles = [(f"{name}: left", left), ("ground truth", with_colorbar(apply_range(gt, rng, valid), rng))]
    for label, d in maps.items():
        epe = float(np.abs(d - gt)[valid].mean())
        tiles.append((f"{label} (EPE {epe:.2f} px)", apply_range(d, rng)))
    return tiles


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True)
    ap.add_argument("--after", required=True)
    ap.add_argument("--real", type=Path, required=True, help="a Middlebury scene folder (im0, im1, disp0.pfm)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    pairs = {"sample": (SAMPLE / "left.png", SAMPLE / "right.png", SAMPLE / "disp_gt.pfm"),
             "real": (args.real / "im0.png", args.real / "im1.png", args.real / "disp0.pfm")}
    tiles = []
    for name, (lp, rp, gp) in pairs.items():
        gt = read_pfm(gp)
        left, right = (np.clip(load_image(p), 0, 255).astype(np.uint8) for p in (lp, rp))
        tiles += row(name, left, right, np.where(np.isfinite(gt), gt, 0), args)
    figure = panel(tiles, columns=5)
    scale = min(1.0, MAX_WIDTH / figure.shape[1])
    save_image(args.out, cv2.resize(figure, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
