"""`litematch rectify`: rectify a raw pair with its calibration and draw epipolar lines to inspect it.

    litematch rectify LEFT RIGHT --calib rig.yaml -o DIR [--alpha 0] [--step 32]

Writes DIR/left.png and DIR/right.png (rectified), DIR/epipolar.png (both side by side with a
horizontal line every --step rows: matching points must sit on one line) and DIR/rectified.yaml
(the rig with its rectification R1 R2 P1 P2 Q, OpenCV FileStorage), and prints the rectified
focal length, baseline and doffs. It refuses an output directory where one of those would
replace an input (the raw frames, the calibration).
"""
from __future__ import annotations

import os
from pathlib import Path

import click
import numpy as np

from ..camera import FORMATS, CalibrationError, StereoRig, write_opencv
from ..camera.overlay import epipolar_overlay
from ..geometry.pointcloud import METRES_PER_UNIT
from ..io import load_image, save_image

OUTPUT_NAMES = ("left.png", "right.png", "epipolar.png", "rectified.yaml")


def _same_file(a: Path, b: Path) -> bool:
    """Whether writing `a` would replace `b`: one path once resolved, or one file by inode (hard links)."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:                  # `a` does not exist yet
        return False


def check_outputs(output: Path, inputs: list[Path]) -> None:
    """Refuse an output directory where a file written would replace one of `inputs`."""
    for name in OUTPUT_NAMES:
        for source in inputs:
            if _same_file(output / name, source):
                raise click.ClickException(f"-o {output}: writing {name} there would overwrite its input {source}; "
                                           "choose another output directory")


@click.command("rectify")
@click.argument("left", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("right", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--calib", multiple=True, required=True, type=click.Path(dir_okay=False, path_type=Path),
              help=f"Calibration (give twice for ROS left + right): {FORMATS}.")
@click.option("--calib-cameras", default=None, metavar="A,B", help="Camera pair of a KITTI or Kalibr file.")
@click.option("--calib-unit", type=click.Choice(sorted(METRES_PER_UNIT)), default=None,
              help="Length unit of the calibration's translation (OpenCV files do not say; metres assumed).")
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output directory.")
@click.option("--alpha", type=click.FloatRange(0, 1), default=0.0, show_default=True,
              help="0 keeps only valid pixels (no black borders), 1 keeps every source pixel.")
@click.option("--step", type=click.IntRange(min=2), default=32, show_default=True,
              help="Rows between the epipolar lines of epipolar.png.")
def command(left: Path, right: Path, calib: tuple[Path, ...], calib_cameras: str | None, calib_unit: str | None,
            output: Path, alpha: float, step: int) -> None:
    """Rectify LEFT RIGHT with --calib and write the rectified pair and an epipolar-line overlay."""
    if len(calib) > 2:
        raise click.UsageError("give --calib once, or twice for a left and a right ROS camera_info file")
    cameras = None if calib_cameras is None else tuple(c.strip() for c in calib_cameras.split(","))
    check_outputs(output, [left, right, *calib])
    try:
        rig = StereoRig.from_file(*calib, cameras=cameras, unit=calib_unit)
        l_img, r_img = load_image(left), load_image(right)
        if l_img.shape != r_img.shape:
            raise CalibrationError(f"{left} is {l_img.shape[1]}x{l_img.shape[0]} but {right} is "
                                   f"{r_img.shape[1]}x{r_img.shape[0]}; a stereo pair has one size")
        geometry = rig.rectification((l_img.shape[1], l_img.shape[0]), alpha=alpha)
        views = [np.clip(np.rint(v), 0, 255).astype(np.uint8) for v in geometry.remap(l_img, r_img)]
        written = [save_image(output / "left.png", views[0]), save_image(output / "right.png", views[1]),
                   save_image(output / "epipolar.png", epipolar_overlay(*views, step=step)),
                   write_opencv(output / "rectified.yaml", rig, geometry)]
    except (ValueError, OSError) as e:
        raise click.ClickException(str(e)) from None
    for path in written:
        click.echo(f"wrote {path}")
    note = " (already rectified: images copied as they are)" if not geometry.needs_remap else ""
    click.echo(f"rectified: focal {geometry.focal:.3f} px, baseline {geometry.baseline:.6g} {rig.unit}, "
               f"doffs {geometry.doffs:.3f} px, cx {geometry.cx:.2f}, cy {geometry.cy:.2f}{note}")
