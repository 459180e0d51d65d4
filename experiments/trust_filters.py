"""How each trust filter (left-right check, confidence threshold, speckle filter) changes the error
over the pixels it keeps, and how many it keeps, on the held-out synthetic set and the real
Middlebury pair.

    pip install scikit-image                         # the real pair ships inside its wheel
    python experiments/trust_filters.py --model base --synthetic 8 --json runs/trust_filters.json

The network runs once per pair and once on the mirrored pair (the right view's disparity); each
filter setting is then applied to those same outputs with `litematch_sdk.runtime.validity`, so rows differ
only by the filter. Errors are pooled over the ground-truth-valid pixels kept (EPE px, D1 and
Bad-1 %); "kept" is the share of those pixels. "occluded caught" is the share of the generator's
occluded pixels that the filters drop (synthetic only, which knows its occlusions).

To measure an older checkpoint, pass its file with `--model` (the model code of this tree loads
every released checkpoint since v3).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

SETTINGS = {"none": {}, "lr 1 px": {"lr_check": 1.0}, "lr 2 px": {"lr_check": 2.0},
            "conf >= 0.3": {"min_confidence": 0.3}, "conf >= 0.5": {"min_confidence": 0.5},
            "speckle 100": {"speckle_size": 100}, "lr 1 + speckle 100": {"lr_check": 1.0, "speckle_size": 100},
            "lr 1 + conf 0.3 + speckle 100": {"lr_check": 1.0, "min_confidence": 0.3, "speckle_size": 100}}


def pairs(args: argparse.Namespace):
    """(name, left, right, gt disparity, gt-valid mask, occluded mask or None)."""
    from litematch_sdk.data.synthetic import heldout_set

    for s in heldout_set(args.synthetic):
        yield "synthetic", s.left, s.right, s.disp, s.valid, s.valid & ~s.noc
    try:
        from skimage.data import stereo_motorcycle
    except ImportError:
        print("note: no scikit-image, so no Middlebury pair (pip install scikit-image)", file=sys.stderr)
        return
    left, right, disp = stereo_motorcycle()
    yield "middlebury", left, right, disp.astype(np.float32), np.isfinite(disp), None


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default="base")
    p.add_argument("--synthetic", type=int, default=16, help="held-out synthetic pairs")
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    from litematch_sdk import StereoMatcher
    from litematch_sdk.runtime.validity import ValidityOptions

    matcher = StereoMatcher(args.model, backend="torch")
    sums: dict[str, dict[str, dict[str, float]]] = {}
    for name, left, right, gt, gt_valid, occluded in pairs(args):
        print(f"{name}: {left.shape[1]}x{left.shape[0]}", file=sys.stderr, flush=True)
        res = matcher.predict(left, right)
        mirrored = matcher.predict(np.ascontiguousarray(right[:, ::-1]), np.ascontiguousarray(left[:, ::-1]))
        d_right = mirrored.disparity[:, ::-1]
        for label, kw in SETTINGS.items():
            keep, _ = ValidityOptions(**kw).apply(res.disparity, res.confidence, d_right)
            m = keep & gt_valid
            err = np.abs(res.disparity - gt)[m]
            acc = sums.setdefault(name, {}).setdefault(label, dict.fromkeys(
                ("pixels", "kept", "abs", "d1", "bad1", "occ", "occ_dropped"), 0.0))
            acc["pixels"] += gt_valid.sum()
            acc["kept"] += m.sum()
            acc["abs"] += err.sum()
            acc["d1"] += ((err > 3) & (err > 0.05 * np.abs(gt[m]))).sum()
            acc["bad1"] += (err > 1).sum()
            if occluded is not None:
                acc["occ"] += occluded.sum()
                acc["occ_dropped"] += (occluded & ~keep).sum()
    table = {name: {label: {"kept_%": 100 * a["kept"] / a["pixels"], "epe": a["abs"] / max(a["kept"], 1),
                            "d1_%": 100 * a["d1"] / max(a["kept"], 1), "bad1_%": 100 * a["bad1"] / max(a["kept"], 1),
                            **({"occluded_caught_%": 100 * a["occ_dropped"] / a["occ"]} if a["occ"] else {})}
                    for label, a in rows.items()} for name, rows in sums.items()}
    for name, rows in table.items():
        print(f"\n{name}\n| filter | kept % | EPE | D1 % | Bad-1 % | occluded caught % |\n|---|---|---|---|---|---|")
        for label, r in rows.items():
            occ = f"{r['occluded_caught_%']:.1f}" if "occluded_caught_%" in r else "–"
            print(f"| {label} | {r['kept_%']:.1f} | {r['epe']:.2f} | {r['d1_%']:.1f} | {r['bad1_%']:.1f} | {occ} |")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"model": args.model, "results": table}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
