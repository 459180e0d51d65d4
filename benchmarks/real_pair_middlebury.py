"""Write one real photograph pair with ground truth as a Middlebury-2014 scene folder.

    pip install scikit-image                    # ships the pair inside its wheel (no download)
    python benchmarks/real_pair_middlebury.py --out /tmp/middlebury-real
    litematch eval --dataset middlebury --root /tmp/middlebury-real --model base --baseline sgbm

The pair is Middlebury 2014's *Motorcycle* (Scharstein et al., GCPR 2014), downsampled 4x by
scikit-image (`skimage.data.stereo_motorcycle`: 500x741, ground-truth disparity 7-60 px, NaN
where unknown). It is the one real, calibrated pair with ground truth that installs offline from
a package registry, so it tells how the synthetic-trained checkpoints transfer to a real scene.
It is not redistributed in this repository (Middlebury's data is for research use), and no
checkpoint was trained on it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from litematch_sdk.io import save_image, write_pfm

#: Calibration of the 4x-downsampled images, from scikit-image's `stereo_motorcycle` docstring.
CALIB = {"f": 994.978, "cx": 311.193, "cy": 254.877, "doffs": 31.086, "baseline": 193.001}


def calib_txt(width: int, height: int) -> str:
    c = CALIB
    cam = f"[{c['f']} 0 {c['cx']}; 0 {c['f']} {c['cy']}; 0 0 1]"
    cam1 = f"[{c['f']} 0 {c['cx'] + c['doffs']}; 0 {c['f']} {c['cy']}; 0 0 1]"
    return (f"cam0={cam}\ncam1={cam1}\ndoffs={c['doffs']}\nbaseline={c['baseline']}\n"
            f"width={width}\nheight={height}\nndisp=64\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="dataset root to create")
    args = p.parse_args(argv)
    try:
        from skimage.data import stereo_motorcycle
    except ImportError:
        print("this script needs scikit-image: pip install scikit-image", file=sys.stderr)
        return 2
    left, right, disp = stereo_motorcycle()
    scene = args.out / "Motorcycle-quarter"
    scene.mkdir(parents=True, exist_ok=True)
    save_image(scene / "im0.png", left)
    save_image(scene / "im1.png", right)
    write_pfm(scene / "disp0.pfm", np.where(np.isfinite(disp), disp, np.inf).astype(np.float32))
    (scene / "calib.txt").write_text(calib_txt(left.shape[1], left.shape[0]))
    valid = np.isfinite(disp)
    print(f"wrote {scene}: {left.shape[1]}x{left.shape[0]}, ground truth on {valid.mean():.1%} of pixels, "
          f"disparity {disp[valid].min():.1f}-{disp[valid].max():.1f} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
