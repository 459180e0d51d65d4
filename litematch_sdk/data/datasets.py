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
from PIL import Image

from ..camera.formats import parse_calib
from ..io import load_image, read_disparity, read_kitti_disparity, read_npy, read_pfm
from ..io.pairing import PairingError, dir_pairs
from ..io.stems import stem_key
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


#: Ground-truth extensions of a folder dataset: float disparity (inf = none) or KITTI 16-bit PNG (/256, 0 = none).
GT_EXTENSIONS = (".pfm", ".npy", ".png")


def _raw_gt(path: Path) -> np.ndarray:
    """A ground-truth file's values as stored (KITTI PNGs divided by 256, 0 kept as 0)."""
    if path.suffix.lower() == ".png":
        return read_kitti_disparity(path)[0]
    return read_pfm(path) if path.suffix.lower() == ".pfm" else read_npy(path)


def _keyed_files(folder: Path, extensions: tuple[str, ...], marker: str) -> dict[str, Path]:
    """The files of `folder` by pairing key (``p0.pfm`` and ``p0_disp.pfm`` are both ``p0``)."""
    found: dict[str, Path] = {}
    for f in sorted(folder.iterdir()):
        if f.is_file() and f.suffix.lower() in extensions:
            key = stem_key(f, folder, (marker,)).replace("/", "_").strip("._") or f.stem
            if key in found:
                raise DatasetError(f"{found[key]} and {f} both give the pair {key!r} its {marker}; keep one")
            found[key] = f
    return found


class Folder(StereoDataset):
    """Your own rectified pairs: ``left/`` and ``right/`` paired by stem as batch inference pairs
    them, ground truth in ``disp/`` and an optional validity mask in ``mask/``, all checked when
    the folder is opened (every file present, sizes equal, values finite or +inf and >= 0)."""

    name = "folder"
    layout = ("<root>/left/<key>.png|jpg|..., <root>/right/<key>.png|jpg|... (p0_left.png + p0_right.png, or the "
              "same name in both), <root>/disp/<key>.pfm|.npy|.png (float px, inf or 0 = no ground truth; .png = "
              "KITTI 16-bit, value/256), optional <root>/mask/<key>.png (non-zero = use the pixel)")

    def _discover(self, root: Path) -> list[PairFiles]:
        for sub in ("left", "right", "disp"):
            if not (root / sub).is_dir():
                raise DatasetError(f"no {self.name} stereo pairs found under {root}: it has no {sub}/ folder; "
                                   f"expected layout: {self.layout}")
        try:
            pairs, unmatched = dir_pairs(root / "left", root / "right")
        except PairingError as e:
            raise DatasetError(f"{e}; expected layout: {self.layout}") from None
        if unmatched:
            raise DatasetError(f"{len(unmatched)} image(s) without a partner: {'; '.join(unmatched[:3])}")
        gts = _keyed_files(root / "disp", GT_EXTENSIONS, "disp")
        masks = _keyed_files(root / "mask", (".png",), "mask") if (root / "mask").is_dir() else {}
        missing = [p.name for p in pairs if p.name not in gts]
        if missing:
            raise DatasetError(f"no ground truth in {root / 'disp'} for {len(missing)} pair(s): "
                               f"{', '.join(missing[:5])}; add disp/<key>{{{','.join(GT_EXTENSIONS)}}} for each")
        files = [PairFiles(p.left, p.right, gts[p.name], masks.get(p.name), p.name) for p in pairs]
        for f in files:
            _check_pair(f)
        return files

    def _read_noc(self, path: Path) -> np.ndarray:
        return load_image(path)[:, :, 0] > 0

    def __getitem__(self, i: int) -> StereoSample:
        sample = super().__getitem__(i)
        if sample.noc is None:              # the mask marks the pixels to use: it narrows `valid`
            return sample
        return StereoSample(left=sample.left, right=sample.right, disp=np.where(sample.noc, sample.disp, 0),
                            valid=sample.noc, noc=None, name=sample.name)


def _check_pair(f: PairFiles) -> None:
    """Refuse a folder pair whose files disagree in size or whose ground truth is not a disparity."""
    sizes = {}
    for path in (f.left, f.right) + ((f.noc,) if f.noc else ()):
        try:
            with Image.open(path) as img:
                sizes[path] = (img.height, img.width)
        except (OSError, ValueError, SyntaxError) as e:
            raise DatasetError(f"{path}: not an image this reader decodes ({e})") from None
    gt = _raw_gt(f.disp)
    if gt.ndim != 2:
        raise DatasetError(f"{f.disp} holds an array of shape {gt.shape}; ground truth must be HxW disparity")
    sizes[f.disp] = gt.shape
    if len(set(sizes.values())) > 1:
        raise DatasetError(f"pair {f.name!r}: its files differ in size (HxW): "
                           + ", ".join(f"{p.name} {h}x{w}" for p, (h, w) in sizes.items()))
    bad = np.isnan(gt) | (gt < 0)
    if bad.any():
        raise DatasetError(f"{f.disp}: {int(bad.sum())} pixels are NaN or negative; store disparity in pixels >= 0 "
                           "(inf or 0 where there is no ground truth)")
    if not (np.isfinite(gt) & (gt > 0)).any():
        raise DatasetError(f"{f.disp}: no pixel has ground truth (all 0 or inf)")


DATASETS: dict[str, type[StereoDataset]] = {
    cls.name: cls for cls in (SceneFlow, Kitti2012, Kitti2015, Middlebury, ETH3D, DrivingStereo, Folder)
}


def open_dataset(name: str, root: str | os.PathLike, **kwargs: Any) -> StereoDataset:
    """The reader for dataset `name` (see `DATASETS`) over `root`; `kwargs` go to its constructor."""
    cls = DATASETS.get(name.lower())
    if cls is None:
        raise DatasetError(f"unknown dataset {name!r}; choose one of {', '.join(DATASETS)}")
    return cls(root, **kwargs)
