"""The files `litematch infer` writes for one pair, on one machine or on a Ray cluster.

A batch writes ``<name>.png`` (coloured disparity, or the panel), and optionally
``<name>_disp<raw suffix>``, ``<name>_conf<confidence suffix>`` and, for a result predicted with a
rig, ``<name>_depth<depth suffix>`` and ``<name>.ply``. Every file is written atomically, so a
file that exists is complete: a pair is done when all its files exist.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..geometry.pointcloud import write_depth
from ..io import save_image
from ..io.targets import write_together
from .result import StereoResult
from .viz import Style, png_text

DepthRange = tuple[float | None, float | None]


@dataclass(frozen=True)
class Targets:
    """The files one pair writes: coloured disparity (or panel), and optionally raw, confidence,
    metric depth and a PLY point cloud (the last two need a result predicted with a rig)."""

    color: Path
    raw: Path | None = None
    confidence: Path | None = None
    depth: Path | None = None
    ply: Path | None = None

    def paths(self) -> list[Path]:
        return [p for p in (self.raw, self.confidence, self.depth, self.ply, self.color) if p is not None]

    def complete(self) -> bool:
        """Whether every file exists (writes are atomic, so an existing file is a whole one)."""
        return all(p.is_file() for p in self.paths())


def batch_suffix(value: str | None, allowed: object, option: str) -> str | None:
    """A batch's raw / confidence extension (``.pfm`` or ``pfm``) checked against `allowed`."""
    if value is None:
        return None
    suffix = value if value.startswith(".") else f".{value}"
    if "/" in suffix or suffix.lower() not in allowed:
        raise ValueError(f"in batch mode {option} takes only an extension, one of {', '.join(allowed)}; "
                         f"got {value!r}")
    return suffix


def batch_targets(out_dir: Path, name: str, raw: str | None, confidence: str | None, depth: str | None = None,
                  ply: bool = False) -> Targets:
    """The files of the pair `name` in a batch writing to `out_dir` (`raw`, `confidence` and
    `depth` are extensions)."""
    return Targets(out_dir / f"{name}.png", raw and out_dir / f"{name}_disp{raw}",
                   confidence and out_dir / f"{name}_conf{confidence}", depth and out_dir / f"{name}_depth{depth}",
                   out_dir / f"{name}.ply" if ply else None)


def write_outputs(result: StereoResult, left: Path, targets: Targets, style: Style,
                  depth_range: DepthRange = (None, None)) -> list[Path]:
    """Render everything first (the picture `style` asks for; a panel shows the result's own left
    view when it carries one, the rectified one with a rig, else `left`), then write the files
    together (`targets.write_together`: temporaries renamed only once all were written), a PNG
    with its colour range in a text chunk; returns the paths. Depth (in the rig's unit, see
    `pointcloud.write_depth`), the point cloud and the panel's depth tile keep the depths inside
    `depth_range`."""
    lo, hi = depth_range
    colored = result.render(style, left if result.image is None else None, (lo, hi))   # the panel's depth tile too
    writes: list[tuple[Path, Callable[[Path], object]]] = []
    if targets.raw is not None:
        writes.append((targets.raw, lambda tmp: result.save(tmp, kind="raw")))
    if targets.confidence is not None:
        writes.append((targets.confidence, lambda tmp: result.save(tmp, kind="confidence")))
    if targets.depth is not None:
        depth, unit = result.to_depth(min_depth=lo, max_depth=hi), result.rectification.unit
        writes.append((targets.depth, lambda tmp: write_depth(tmp, depth, unit)))
    if targets.ply is not None:
        cloud = result.to_points(min_depth=lo, max_depth=hi)
        writes.append((targets.ply, cloud.save))
    writes.append((targets.color, lambda tmp: save_image(tmp, colored, text=png_text(result.metadata["color_range"]))))
    return write_together(writes)        # all or nothing: a failed write leaves the previous set
