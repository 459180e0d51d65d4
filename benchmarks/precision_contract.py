"""The reduced-precision contract (mean |delta d| <= 0.02 px, Bad-1 within 0.3 points) of a trained model.

bf16 (or f16) against f32 on the same backend, on the bundled sample pair and the real Middlebury
pair (scikit-image's copy), at a longest side of 256 px as tests/test_precision.py runs it on the
tiny random model, whose near-flat output makes that test weak:

    python benchmarks/precision_contract.py --model litematch-base-synth-v4 --backend openvino
    python benchmarks/precision_contract.py --model base --backend torch --precision bf16
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from litematch_sdk import StereoMatcher
from litematch_sdk.evaluation.metrics import error_counts
from litematch_sdk.io import load_image, read_disparity

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "data"


def pairs() -> dict[str, tuple[np.ndarray, ...]]:
    gt, valid = read_disparity(EXAMPLES / "disp_gt.pfm")
    out = {"bundled": (load_image(EXAMPLES / "left.png"), load_image(EXAMPLES / "right.png"), gt, valid)}
    try:
        from skimage.data import stereo_motorcycle
    except ImportError:
        print("scikit-image missing: the real pair is skipped (pip install scikit-image)")
        return out
    left, right, gt = stereo_motorcycle()
    valid = np.isfinite(gt) & (gt > 0)
    out["middlebury"] = (left, right, np.where(valid, gt, 0).astype(np.float32), valid)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="base", help="manifest name, .pt or .onnx")
    ap.add_argument("--backend", default="openvino", choices=("torch", "onnxruntime", "openvino"))
    ap.add_argument("--precision", default="bf16", help="the reduced precision (bf16 or f16)")
    ap.add_argument("--max-side", type=int, default=256)
    args = ap.parse_args()
    full = StereoMatcher(args.model, backend=args.backend, precision="f32")
    reduced = StereoMatcher(args.model, backend=args.backend, precision=args.precision)
    print(f"{args.model} on {args.backend}: {reduced.info['precision']} against {full.info['precision']}, "
          f"max side {args.max_side}")
    for name, (left, right, gt, valid) in pairs().items():
        a = reduced.predict(left, right, max_side=args.max_side).disparity
        b = full.predict(left, right, max_side=args.max_side).disparity
        bad1 = [error_counts(d, gt, valid).metrics()["bad1"] for d in (a, b)]
        print(f"{name}: mean |delta d| {np.abs(a - b).mean():.4f} px, max {np.abs(a - b).max():.2f} px, "
              f"Bad-1 {bad1[0]:.2f} vs {bad1[1]:.2f} %")


if __name__ == "__main__":
    main()
