"""Readers for public stereo benchmarks, each yielding `StereoSample`s.

Every reader indexes its pairs at construction (sorted, so the order is stable),
fails early with the expected layout when none are found, and decodes a pair only
when it is indexed. `valid` marks finite, positive ground truth; `noc` (where the
dataset has it) is the non-occluded subset of `valid`.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..camera.formats import parse_calib
from ..io import load_image, read_disparity, read_kitti_disparity
from .sample import StereoSample

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")


class DatasetError(ValueError):
    """A dataset root that is missing, empty or incomplete."""


@dataclass(frozen=True)
class PairFiles:
    """The files of one sample; `noc` is None where the dataset has no occlusion mask."""

    left: Path
    right: Path
    disp: Path
    noc: Path | None
    name: str


def _read_rgb8(path: Path) -> np.ndarray:
    return np.rint(load_image(path)).astype(np.uint8)


def _read_mask255(path: Path) -> np.ndarray:
    """A Middlebury/ETH3D occlusion mask: 255 = non-occluded."""
    return np.rint(load_image(path)[:, :, 0]) == 255


def _require(path: Path) -> Path:
    if not path.is_file():
        raise DatasetError(f"incomplete dataset: {path} is missing; re-extract the dataset archive")
    return path


def _find_image(folder: Path, stem: str) -> Path:
    for ext in IMAGE_EXTENSIONS:
        if (p := folder / f"{stem}{ext}").is_file():
            return p
    raise DatasetError(f"incomplete dataset: no {stem}{{{','.join(IMAGE_EXTENSIONS)}}} in {folder}")


class StereoDataset:
    """Base reader: subclasses set `name`, `layout` and implement `_discover`."""

    name: ClassVar[str]
    layout: ClassVar[str]

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.name} root {self.root} is not a directory; expected layout: {self.layout}")
        self.pairs = sorted(self._discover(self.root), key=lambda p: p.name)
        if not self.pairs:
            raise DatasetError(f"no {self.name} stereo pairs found under {self.root}; expected layout: {self.layout}")

    def _discover(self, root: Path) -> list[PairFiles]:
        raise NotImplementedError

    def _read_noc(self, path: Path) -> np.ndarray:
        return _read_mask255(path)

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> StereoSample:
        f = self.pairs[i]
        disp, valid = read_disparity(f.disp)
        noc = None if f.noc is None else self._read_noc(f.noc) & valid
        return StereoSample(left=_read_rgb8(f.left), right=_read_rgb8(f.right),
                            disp=disp, valid=valid, noc=noc, name=f.name)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(root={str(self.root)!r}, pairs={len(self)})"


class SceneFlow(StereoDataset):
    """FlyingThings3D / Monkaa / Driving: PNG frames with PFM disparity, any nesting depth."""

    name = "sceneflow"
    layout = ("<root>/**/frames_cleanpass/<...>/left/*.png and <...>/right/*.png (frames_finalpass with "
              "render_pass='final'), disparity/<...>/left/*.pfm beside the frames folder")

    def __init__(self, root: str | os.PathLike, render_pass: str = "clean") -> None:
        if render_pass not in ("clean", "final"):
            raise DatasetError(f"unknown Scene Flow render pass {render_pass!r}; use 'clean' or 'final'")
        self.frames_dir = f"frames_{render_pass}pass"
        super().__init__(root)

    def _discover(self, root: Path) -> list[PairFiles]:
        pairs = []
        for frames in root.rglob(self.frames_dir):
            for left in frames.rglob("left/*.png"):
                rel = left.relative_to(frames)
                pairs.append(PairFiles(
                    left=left,
                    right=_require(left.parent.with_name("right") / left.name),
                    disp=_require((frames.with_name("disparity") / rel).with_suffix(".pfm")),
                    noc=None,
                    name=(frames.relative_to(root).parent / rel.parent.parent / left.stem).as_posix(),
                ))
        return pairs


def _kitti_layout(dirs: tuple[str, ...]) -> str:
    return ", ".join(f"<root>/{d}/*_10.png" for d in dirs) + " (root is KITTI's training folder)"


class _Kitti(StereoDataset):
    """KITTI: the frames with ground truth (one per disparity PNG) of a `training` folder."""

    dirs: ClassVar[tuple[str, str, str, str]]   # left, right, disparity (all), disparity (non-occluded)

    def _discover(self, root: Path) -> list[PairFiles]:
        left, right, occ, noc = (root / d for d in self.dirs)
        return [PairFiles(left=_require(left / d.name), right=_require(right / d.name), disp=d,
                          noc=_require(noc / d.name), name=d.stem)
                for d in (occ.glob("*.png") if occ.is_dir() else [])]

    def _read_noc(self, path: Path) -> np.ndarray:
        return read_kitti_disparity(path)[1]


class Kitti2012(_Kitti):
    name = "kitti2012"
    dirs = ("colored_0", "colored_1", "disp_occ", "disp_noc")
    layout = _kitti_layout(dirs)


class Kitti2015(_Kitti):
    name = "kitti2015"
    dirs = ("image_2", "image_3", "disp_occ_0", "disp_noc_0")
    layout = _kitti_layout(dirs)


def _rel_name(path: Path, root: Path) -> str:
    return path.name if path == root else path.relative_to(root).as_posix()


class _SceneDirs(StereoDataset):
    """One folder per scene with im0.png, im1.png, a PFM disparity and optional mask0nocc.png."""

    disp_files: ClassVar[tuple[str, ...]]   # the first one present in a scene folder is used

    def _discover(self, root: Path) -> list[PairFiles]:
        found: dict[Path, Path] = {}
        for fname in reversed(self.disp_files):
            found.update((d.parent, d) for d in root.rglob(fname))
        return [PairFiles(left=_require(s / "im0.png"), right=_require(s / "im1.png"), disp=d,
                          noc=(s / "mask0nocc.png") if (s / "mask0nocc.png").is_file() else None,
                          name=_rel_name(s, root))
                for s, d in found.items()]

    def calib(self, i: int) -> dict[str, Any]:
        """The parsed ``calib.txt`` of sample `i` (see `parse_calib`)."""
        return parse_calib(_require(self.pairs[i].left.parent / "calib.txt"))


class Middlebury(_SceneDirs):
    """Middlebury 2014 (disp0.pfm, inf = invalid) and MiddEval3 (disp0GT.pfm) scene folders."""

    name = "middlebury"
    disp_files = ("disp0.pfm", "disp0GT.pfm")
    layout = "<root>/**/<scene>/im0.png, im1.png, disp0.pfm (or disp0GT.pfm), calib.txt [, mask0nocc.png]"


class ETH3D(_SceneDirs):
    """ETH3D two-view training scenes with the ground-truth archive extracted into them."""

    name = "eth3d"
    disp_files = ("disp0GT.pfm",)
    layout = "<root>/**/<scene>/im0.png, im1.png, disp0GT.pfm, mask0nocc.png"


class DrivingStereo(StereoDataset):
    """DrivingStereo full-size frames with KITTI-style 16-bit disparity PNGs."""

    name = "drivingstereo"
    layout = ("<root>/**/left-image-full-size/<name>.{png,jpg}, right-image-full-size/<name>.{png,jpg}, "
              "disparity-map-full-size/<name>.png")

    def _discover(self, root: Path) -> list[PairFiles]:
        pairs = []
        for disp_dir in root.rglob("disparity-map-full-size"):
            for d in disp_dir.rglob("*.png"):
                rel = d.relative_to(disp_dir).parent
                pairs.append(PairFiles(
                    left=_find_image(disp_dir.with_name("left-image-full-size") / rel, d.stem),
                    right=_find_image(disp_dir.with_name("right-image-full-size") / rel, d.stem),
                    disp=d, noc=None,
                    name=(disp_dir.parent.relative_to(root) / rel / d.stem).as_posix()))
        return pairs


DATASETS: dict[str, type[StereoDataset]] = {
    cls.name: cls for cls in (SceneFlow, Kitti2012, Kitti2015, Middlebury, ETH3D, DrivingStereo)
}


def open_dataset(name: str, root: str | os.PathLike, **kwargs: Any) -> StereoDataset:
    """The reader for dataset `name` (see `DATASETS`) over `root`; `kwargs` go to its constructor."""
    cls = DATASETS.get(name.lower())
    if cls is None:
        raise DatasetError(f"unknown dataset {name!r}; choose one of {', '.join(DATASETS)}")
    return cls(root, **kwargs)
