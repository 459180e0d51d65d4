"""`litematch infer`'s camera options: a calibration, metric depth, a point cloud and the trust filters.

    litematch infer LEFT RIGHT -o disp.png --calib rig.yaml --depth depth.png --ply cloud.ply \\
        [--lr-check [PX]] [--min-confidence C] [--speckle-size N] [--min-depth M] [--max-depth M]

With ``--calib`` the raw pair is rectified first (`litematch_sdk.camera`) and every output refers
to the rectified left view. ``--depth`` writes .npy / .pfm (float32 in the calibration's unit, NaN
invalid) or .png (16-bit, millimetres, 0 invalid); ``--ply`` a binary PLY of the valid pixels in
the rectified left camera's frame, coloured by the rectified left image. In batch mode both take
an extension and write ``<name>_depth<ext>`` and ``<name>.ply``; with ``--ray`` the rig travels
to every worker. ``--colorbar`` and ``--panel`` label metres from the rig (its unit converted).

An already rectified pair known by its focal length and baseline (KITTI-style data) needs no file:

    litematch infer LEFT RIGHT -o disp.png --fx 721.5 --baseline 0.54 [--cx 609.6 --cy 172.9] [--doffs 0] \
        --depth depth.png --ply cloud.ply

builds the same rectified rig (`StereoRig.rectified_pair`): depth = fx * baseline / (d + doffs) in
metres, the cloud with the principal point (--cx, --cy; the image centre when not given).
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
from .option_groups import folded

_OPTIONS = [
    click.option("--calib", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
                 help=f"Calibration of the raw pair, rectified first (give twice for ROS left + right): {FORMATS}."),
    click.option("--calib-cameras", default=None, metavar="A,B",
                 help="The camera pair of a KITTI (02,03) or Kalibr (cam0,cam1) calibration."),
    click.option("--calib-unit", type=click.Choice(sorted(METRES_PER_UNIT)), default=None,
                 help="Length unit of the calibration's translation (OpenCV files do not say; metres assumed)."),
    click.option("--depth", default=None,
                 help="Write metric depth (needs --calib, or --fx and --baseline): .npy/.pfm float32 in the "
                      "calibration's unit (metres with --baseline), or .png 16-bit millimetres (0 = invalid). "
                      "Batch: an extension."),
    click.option("--ply", default=None, help="Write the valid pixels as a coloured PLY point cloud (needs --calib, "
                                             "or --fx and --baseline). Batch: .ply"),
    click.option("--cx", type=float, default=None,
                 help="With --fx/--baseline: the left principal point's x (px). [default: the image centre]"),
    click.option("--cy", type=float, default=None,
                 help="With --fx/--baseline: the principal point's y (px). [default: the image centre]"),
    click.option("--doffs", type=float, default=None,
                 help="With --fx/--baseline: cx_right - cx_left (px; Middlebury's doffs). [default: 0]"),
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
    """Add the camera options to a click command (they arrive as one dict, ``metric_kw``)."""
    return folded("metric_kw", _OPTIONS, dict)(command)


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
    batch. Both are written with the pair's other files (`litematch_sdk.runtime.result_files.write_outputs`).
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
                     max_depth: float | None, cx: float | None = None, cy: float | None = None,
                     doffs: float | None = None, fx: float | None = None,
                     baseline: float | None = None) -> "MetricOutputs":
        filters = {k: v for k, v in (("lr_check", lr_check), ("min_confidence", min_confidence),
                                     ("speckle_size", speckle_size)) if v is not None}
        needs_camera = [o for o, v in (("--depth", depth), ("--ply", ply), ("--min-depth", min_depth),
                                       ("--max-depth", max_depth)) if v is not None]
        needs_calib = [o for o, v in (("--calib-cameras", calib_cameras), ("--calib-unit", calib_unit))
                       if v is not None]
        focal = [o for o, v in (("--cx", cx), ("--cy", cy), ("--doffs", doffs)) if v is not None]
        if calib and focal:
            raise click.UsageError(f"--calib gives the principal point and doffs: drop {', '.join(focal)}")
        if not calib:
            if needs_calib:
                raise click.UsageError(f"{', '.join(needs_calib)} need --calib")
            if fx is None and (needs_camera or focal):
                raise click.UsageError(f"{', '.join(needs_camera + focal)} need --calib, or --fx and --baseline "
                                       "for a rectified pair: the focal length, baseline and principal-point "
                                       "offset give the depth")
            if not (needs_camera or focal):
                return cls(filters=filters)
            if (cx is None) != (cy is None):
                raise click.UsageError("give --cx and --cy together (or neither: the image centre)")
        depth = cls._checked_outputs(depth, ply, batch)
        if not calib:
            rig = StereoRig.rectified_pair(fx, baseline, cx=cx, cy=cy, doffs=doffs or 0.0)   # type: ignore[arg-type]
            return cls(rig, depth, ply, (min_depth, max_depth), filters)
        if len(calib) > 2:
            raise click.UsageError("give --calib once, or twice for a left and a right ROS camera_info file")
        cameras = None
        if calib_cameras is not None:
            cameras = tuple(c.strip() for c in calib_cameras.split(","))
            if len(cameras) != 2 or not all(cameras):
                raise click.UsageError("--calib-cameras takes two names, e.g. 02,03 or cam0,cam1; "
                                       f"got {calib_cameras!r}")
        try:
            rig = StereoRig.from_file(*calib, cameras=cameras, unit=calib_unit)
        except CalibrationError as e:
            raise click.ClickException(str(e)) from None
        return cls(rig, depth, ply, (min_depth, max_depth), filters)

    @staticmethod
    def _checked_outputs(depth: str | None, ply: str | None, batch: bool) -> str | None:
        """`depth` as the run writes it (a path, or a batch's extension), both extensions checked."""
        if ply is not None:
            _extension(ply, (".ply",), "--ply", batch)
        if depth is None:
            return None
        ext = _extension(depth, DEPTH_EXTENSIONS, "--depth", batch)
        return ext if batch else depth

    def options(self, **more: Any) -> PredictOptions:
        """The predict options these camera options stand for, with `more` (size, style)."""
        lo, hi = self.depth_range
        return PredictOptions(rig=self.rig, min_depth=lo, max_depth=hi, **self.filters, **more)
