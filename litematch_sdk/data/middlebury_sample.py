"""One real photograph pair with ground truth, written as a Middlebury-2014 scene folder.

The pair is Middlebury 2014's *Motorcycle* (Scharstein et al., GCPR 2014), downsampled 4x by
scikit-image (`skimage.data.stereo_motorcycle`: 741x500, ground-truth disparity 7-60 px, NaN where
unknown). It is the one real, calibrated pair with ground truth that installs offline from a
package registry, so it tells how the synthetic-trained starters transfer to a real scene. It is
not redistributed with the SDK (Middlebury's data is for research use); no starter was trained on
it. `litematch data middlebury --out DIR` writes it; `litematch eval --dataset middlebury --root
DIR` reads it.
"""
from __future__ import annotations

from os import PathLike
from pathlib import Path

import numpy as np

from ..io import save_image, write_pfm

#: Calibration of the 4x-downsampled images, from scikit-image's `stereo_motorcycle` docstring.
CALIB = {"f": 994.978, "cx": 311.193, "cy": 254.877, "doffs": 31.086, "baseline": 193.001}
SCENE = "Motorcycle-quarter"


def calib_txt(width: int, height: int) -> str:
    """Middlebury's calib.txt for the pair (cam1's principal point is cam0's plus doffs)."""
    c = CALIB
    cam = f"[{c['f']} 0 {c['cx']}; 0 {c['f']} {c['cy']}; 0 0 1]"
    cam1 = f"[{c['f']} 0 {c['cx'] + c['doffs']}; 0 {c['f']} {c['cy']}; 0 0 1]"
    return (f"cam0={cam}\ncam1={cam1}\ndoffs={c['doffs']}\nbaseline={c['baseline']}\n"
            f"width={width}\nheight={height}\nndisp=64\n")


def write_motorcycle(root: str | PathLike[str]) -> tuple[Path, str]:
    """Write ``root/Motorcycle-quarter/`` (im0.png, im1.png, disp0.pfm, calib.txt); return the scene
    folder and a one-line summary. Needs scikit-image, whose wheel holds the pair (no download)."""
    try:
        from skimage.data import stereo_motorcycle
    except ImportError:
        raise ImportError("the Middlebury sample pair ships inside scikit-image's wheel: pip install scikit-image",
                          name="skimage") from None
    left, right, disp = stereo_motorcycle()
    scene = Path(root) / SCENE
    scene.mkdir(parents=True, exist_ok=True)
    save_image(scene / "im0.png", left)
    save_image(scene / "im1.png", right)
    write_pfm(scene / "disp0.pfm", np.where(np.isfinite(disp), disp, np.inf).astype(np.float32))
    (scene / "calib.txt").write_text(calib_txt(left.shape[1], left.shape[0]))
    valid = np.isfinite(disp)
    return scene, (f"{left.shape[1]}x{left.shape[0]}, ground truth on {valid.mean():.1%} of pixels, "
                   f"disparity {disp[valid].min():.1f}-{disp[valid].max():.1f} px")
