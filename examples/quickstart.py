"""The ten-line tour: disparity of the bundled sample pair, saved coloured and raw.

    python examples/quickstart.py                           # trained "base" weights
    python examples/quickstart.py --gt examples/data/disp_gt.pfm
    python examples/quickstart.py --random-weights          # no weights yet: runs, but meaningless

Writes OUT/disparity.png (coloured) and OUT/disparity.pfm (raw float32 pixels).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from litematch_sdk import StereoMatcher, StereoResult
from litematch_sdk.evaluation.metrics import error_counts
from litematch_sdk.io import read_disparity
from litematch_sdk.runtime.matcher import BACKENDS

DATA = Path(__file__).parent / "data"


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--left", type=Path, default=DATA / "left.png", help="left image (default: sample)")
    p.add_argument("--right", type=Path, default=DATA / "right.png", help="right image (default: sample)")
    p.add_argument("--gt", type=Path, help="ground-truth disparity (.pfm/.png/.npy): print EPE and D1")
    p.add_argument("--out", type=Path, default=Path("quickstart_out"), help="output directory")
    p.add_argument("--model", default="base", help="manifest name, .pt checkpoint or .onnx graph")
    p.add_argument("--backend", choices=BACKENDS, default="auto")
    p.add_argument("--random-weights", action="store_true", help="untrained model (for tests and demos)")
    return p.parse_args()


def report_accuracy(result: StereoResult, gt_path: Path) -> None:
    gt, valid = read_disparity(gt_path)
    # score what the raw file holds: a pixel the result marks invalid is stored as inf and reads back as 0
    m = error_counts(np.where(result.valid, result.disparity, 0), gt, valid).metrics()
    print(f"EPE {m['epe']:.4f} px, D1 {m['d1']:.2f} % over {int(valid.sum())} ground-truth pixels")


def main() -> None:
    args = parse_args()
    matcher = StereoMatcher(args.model, backend=args.backend, random_init=args.random_weights)
    result = matcher.predict(args.left, args.right)
    meta, d = result.metadata, result.disparity[result.valid]
    print(f"backend {meta['backend']} on {meta['device']}, {meta['input_size'][1]}x{meta['input_size'][0]} px, "
          f"{meta['latency_ms']['total']:.1f} ms ({meta['latency_ms']['model']:.1f} ms in the network)")
    print(f"disparity {d.min():.2f}..{d.max():.2f} px over {d.size} valid pixels" if d.size else "no valid disparity")
    for path in (result.save(args.out / "disparity.png"), result.save(args.out / "disparity.pfm")):
        print(f"wrote {path}")
    if args.gt is not None:
        report_accuracy(result, args.gt)


if __name__ == "__main__":
    try:
        main()
    except (ValueError, OSError) as e:        # the SDK's input and weights errors: one line, exit code 1
        sys.exit(f"error: {e}")
