"""The reduced-precision contract (mean |delta d| <= 0.02 px, Bad-1 within 0.3 points) of a trained model.

bf16 (or f16) against f32 on the same backend, on the bundled sample pair and the real Middlebury
pair (scikit-image's copy), at a longest side of 256 px as tests/test_precision.py runs it on the
tiny random model, whose near-flat output makes that test weak, and on the first ``--heldout`` pairs
of the fixed held-out synthetic set at their own 256x512 (0 skips them). Besides the mean it prints
how much of it the pixels moved by more than 1 px carry (arg-max flips between near-tied bins) and
the median (the smooth part):

    python benchmarks/precision_contract.py --model litematch-base-synth-v5 --backend openvino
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
    ap.add_argument("--heldout", type=int, default=16, help="held-out synthetic pairs (0: none)")
    args = ap.parse_args()
    full = StereoMatcher(args.model, backend=args.backend, precision="f32")
    reduced = StereoMatcher(args.model, backend=args.backend, precision=args.precision)
    print(f"{args.model} on {args.backend}: {reduced.info['precision']} against {full.info['precision']}, "
          f"max side {args.max_side}")
    for name, (left, right, gt, valid) in pairs().items():
        a = reduced.predict(left, right, max_side=args.max_side).disparity
        b = full.predict(left, right, max_side=args.max_side).disparity
        bad1 = [error_counts(d, gt, valid).metrics()["bad1"] for d in (a, b)]
        print(f"{name}: {spread(np.abs(a - b))}, Bad-1 {bad1[0]:.2f} vs {bad1[1]:.2f} %")
    if args.heldout:
        from litematch_sdk.data.synthetic import heldout_set

        deltas = [np.abs(reduced.predict(s.left, s.right).disparity - full.predict(s.left, s.right).disparity)
                  for s in heldout_set(args.heldout)]
        print(f"held-out synthetic x{args.heldout} (256x512): {spread(np.concatenate([d.ravel() for d in deltas]))}")


def spread(delta: np.ndarray) -> str:
    """Mean, median and max of |delta d|, and the share of the mean carried by pixels moved > 1 px."""
    flips = delta > 1
    share = 100 * delta[flips].sum() / max(delta.sum(), 1e-12)
    return (f"mean |delta d| {delta.mean():.4f} px (median {np.median(delta):.4f}, max {delta.max():.2f}; "
            f"{100 * flips.mean():.2f} % of pixels > 1 px carry {share:.0f} %)")


if __name__ == "__main__":
    main()
