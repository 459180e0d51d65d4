"""The disparity-range warning on ground truth: synthetic pairs with disparity up to 300 px, and the bundled sample.

    python experiments/disparity_range.py [--seeds 8]

For each procedural pair (seeds 0..N-1, 96x384, `render_pair(max_disp=300)`) it prints the share of
valid pixels beyond the network's range (> max_disp), the share `check_range` measures in the top
bins, whether the warning fires, and the same at --scale 0.5; then the bundled sample's figures.
Ground-truth disparities stand in for predictions (a network at its limit piles its output there).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from litematch_sdk.core.config import LiteMatchConfig
from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.io import read_disparity
from litematch_sdk.runtime.disparity_range import check_range

SAMPLE = Path(__file__).resolve().parents[1] / "examples" / "data" / "disp_gt.pfm"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=8)
    args = p.parse_args()
    cfg = LiteMatchConfig()
    limit = {"max_disp": cfg.max_disp, "disp_bins": cfg.disp_bins}
    print(f"{'pair':<14} {'max GT px':>9} {'> max_disp':>10} {'top bins':>9} {'warns':>6} {'at 0.5':>7}")
    rows = [(f"synthetic-{seed}", *read_pair(seed)) for seed in range(args.seeds)]
    rows.append(("bundled sample", *read_disparity(SAMPLE)))
    for name, disp, valid in rows:
        full, half = check_range(disp, valid, **limit), check_range(disp, valid, **limit, scale=0.5)
        beyond = float(np.mean(disp[valid] > cfg.max_disp))
        print(f"{name:<14} {disp[valid].max():9.1f} {beyond:10.1%} {full.top_bin_share:9.1%} "
              f"{'yes' if full.warning() else 'no':>6} {'yes' if half.warning() else 'no':>7}")


def read_pair(seed: int) -> tuple[np.ndarray, np.ndarray]:
    s = render_pair(seed, 96, 384, max_disp=300.0, photometric=False)
    return s.disp, s.disp > 0


if __name__ == "__main__":
    main()
