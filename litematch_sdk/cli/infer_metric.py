"""`litematch infer`'s camera options: a calibration, metric depth, a point cloud and the trust filters.

    litematch infer LEFT RIGHT -o disp.png --calib rig.yaml --depth depth.png --ply cloud.ply \\
        [--lr-check [PX]] [--min-confidence C] [--speckle-size N] [--min-depth M] [--max-depth M]

With ``--calib`` the raw pair is rectified first (`litematch_sdk.camera`) and every output refers
to the rectified left view. ``--depth`` writes .npy / .pfm (float32 in the calibration's unit, NaN
invalid) or .png (16-bit, millimetres, 0 invalid); ``--ply`` a binary PLY of the valid pixels in
the rectified left camera's frame, coloured by the rectified left image. In batch mode both take
an extension and write ``<name>_depth<ext>`` and ``<name>.ply``; with ``--ray`` the rig travels
to every worker. ``--colorbar`` and ``--panel`` label metres from the rig (its unit converted).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import click

from ..camera import FORMATS, CalibrationError, StereoRig
from ..geometry.pointcloud import DEPTH_EXTENSIONS, METRES_PER_UNIT
from ..runtime.options import PredictOptions

_OPTIONS = [
    click.option("--calib", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
                 help=f"Calibration of the raw pair, rectified first (give twice for ROS left + right): {FORMATS}."),
    click.option("--calib-cameras", default=None, metavar="A,B",
                 help="The camera pair of a KITTI (02,03) or Kalibr (cam0,cam1) calibration."),
    click.option("--calib-unit", type=click.Choice(sorted(METRES_PER_UNIT)), default=None,
                 help="Length unit of the calibration's translation (OpenCV files do not say; metres assumed)."),
    click.option("--depth", default=None,
                 help="Write metric depth (needs --calib): .npy/.pfm float32 in the calibration's unit, or .png "
                      "16-bit millimetres (0 = invalid). Batch: an extension."),
    click.option("--ply", default=None, help="Write the valid pixels as a coloured PLY point cloud (needs --calib). "
                                             "Batch: .ply"),
    click.option("--lr-check", type=click.FloatRange(min=0, min_open=True), is_flag=False, flag_value=1.0,
                 default=None, metavar="[PX]",
                 help="Left-right check: invalidate pixels whose two views disagree by more than PX (default 1) "
                      "pixels; runs the network twice."),
    click.option("--min-confidence", type=click.FloatRange(0, 1), default=None,
                 help="Invalidate pixels whose confidence is below this (0..1)."),
    click.option("--speckle-size", type=click.IntRange(min=1), default=None,
                 help="Invalidate blobs of at most this many pixels (flying pixels, islands)."),
    click.option("--min-depth", type=click.FloatRange(min=0, min_open=True), default=None,
                 help="Drop depth and points nearer than this (calibration unit)."),
    click.option("--max-depth", type=click.FloatRange(min=0, min_open=True), default=None,
                 help="Drop depth and points farther than this (calibration unit)."),
]


def metric_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """Add the camera options to a click command (they arrive as keyword arguments)."""
    for option in reversed(_OPTIONS):
        command = option(command)
    return command


def _extension(value: str, allowed: tuple[str, ...], option: str, batch: bool) -> str:
    ext = (value if value.startswith(".") else f".{value}") if batch else Path(value).suffix
    if ext.lower() not in allowed or (batch and "/" in ext):
        what = "takes only an extension" if batch else "must end in"
        raise click.ClickException(f"{option} {what} one of {', '.join(allowed)}; got {value!r}")
    return ext


@dataclass
class MetricOutputs:
    """The camera options of one `litematch infer` run, checked, with the rig read once.

    `depth` is a path (one pair) or an extension (batch, ``.npy``); `ply` a path, or ``.ply`` in a
    batch. Both are written with the pair's other files (`litematch_sdk.runtime.outputs.write_outputs`).
    """

    rig: StereoRig | None = None
    depth: str | None = None
    ply: str | None = None
    depth_range: tuple[float | None, float | None] = (None, None)
    filters: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_options(cls, *, batch: bool, calib: tuple[Path, ...], calib_cameras: str | None,
                     calib_unit: str | None, depth: str | None, ply: str | None, lr_check: float | None,
                     min_confidence: float | None, speckle_size: int | None, min_depth: float | None,
                     max_depth: float | None) -> "MetricOutputs":
        filters = {k: v for k, v in (("lr_check", lr_check), ("min_confidence", min_confidence),
                                     ("speckle_size", speckle_size)) if v is not None}
        needs_rig = [o for o, v in (("--depth", depth), ("--ply", ply), ("--min-depth", min_depth),
                                    ("--max-depth", max_depth), ("--calib-cameras", calib_cameras),
                                    ("--calib-unit", calib_unit)) if v is not None]
        if not calib:
            if needs_rig:
                raise click.UsageError(f"{', '.join(needs_rig)} need --calib: the calibration gives the focal "
                                       "length, baseline and principal-point offset of the depth")
            return cls(filters=filters)
        if len(calib) > 2:
            raise click.UsageError("give --calib once, or twice for a left and a right ROS camera_info file")
        cameras = None
        if calib_cameras is not None:
            cameras = tuple(c.strip() for c in calib_cameras.split(","))
            if len(cameras) != 2 or not all(cameras):
                raise click.UsageError("--calib-cameras takes two names, e.g. 02,03 or cam0,cam1; "
                                       f"got {calib_cameras!r}")
        if depth is not None:
            ext = _extension(depth, DEPTH_EXTENSIONS, "--depth", batch)
            depth = ext if batch else depth
        if ply is not None:
            _extension(ply, (".ply",), "--ply", batch)
        try:
            rig = StereoRig.from_file(*calib, cameras=cameras, unit=calib_unit)
        except CalibrationError as e:
            raise click.ClickException(str(e)) from None
        return cls(rig, depth, ply, (min_depth, max_depth), filters)

    def options(self, **more: Any) -> PredictOptions:
        """The predict options these camera options stand for, with `more` (size, style)."""
        lo, hi = self.depth_range
        return PredictOptions(rig=self.rig, min_depth=lo, max_depth=hi, **self.filters, **more)
