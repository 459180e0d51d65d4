"""Regenerates the bundled sample pair: python examples/data/make_sample.py

Seed 20_000_000 lies outside both the training seeds and the held-out set.
"""
from pathlib import Path

from litematch_sdk.data.synthetic import render_pair
from litematch_sdk.io import save_image, write_disparity

SEED, HEIGHT, WIDTH = 20_000_000, 320, 640

if __name__ == "__main__":
    here = Path(__file__).parent
    s = render_pair(SEED, HEIGHT, WIDTH)
    save_image(here / "left.png", s.left)
    save_image(here / "right.png", s.right)
    write_disparity(here / "disp_gt.pfm", s.disp)
    print(f"wrote {here}/left.png, right.png, disp_gt.pfm ({HEIGHT}x{WIDTH}, max disparity {s.disp.max():.1f} px)")
