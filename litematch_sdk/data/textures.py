"""Natural-image textures for the procedural generator: random patches of photographs you supply.

    pool = TexturePool.from_dir("textures/")          # any folder of .png/.jpg photographs
    render_pair(seed, 128, 256, textures=pool)        # some layers now wear photo patches

Photographs give the surfaces natural image statistics (edges, shading, clutter) that noise and
stripes lack. Never put an image of a pair you evaluate on into the pool.
`copy_skimage_textures(folder)` fills a folder with the pool the shipped starters trained on.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np

from ..io import load_image
from .datasets import IMAGE_EXTENSIONS

#: Public-domain / CC0 photographs and textures inside scikit-image's wheel (terms: the
#: `skimage.data` docstrings) that the shipped starters trained on. Motorcycle, the real pair
#: we evaluate on, is deliberately absent.
SKIMAGE_TEXTURES = ("astronaut.png", "brick.png", "camera.png", "cell.png", "chelsea.png", "clock_motion.png",
                    "coffee.png", "coins.png", "color.png", "grass.png", "gravel.png", "hubble_deep_field.jpg",
                    "ihc.png", "moon.png", "page.png", "retina.jpg", "rocket.jpg", "text.png")
#: Longest side a photograph is stored at (bounds memory; patches are cut from this).
MAX_SIDE = 1024


def image_files(folder: str | os.PathLike) -> list[Path]:
    """The image files directly in `folder`, sorted by name (the pool's order); [] if none."""
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)


class TexturePool:
    """Photographs held as float32 RGB 0..1; `patch` cuts a randomly scaled, flipped window."""

    def __init__(self, images: list[np.ndarray], names: list[str]) -> None:
        if not images:
            raise ValueError("a TexturePool needs at least one image")
        self.images, self.names = images, names

    @classmethod
    def from_dir(cls, folder: str | os.PathLike) -> TexturePool:
        """Every image file directly in `folder` (sorted by name, so the pool is reproducible)."""
        root = Path(folder)
        if not root.is_dir():
            raise ValueError(f"texture folder {root} does not exist; pass a folder of photographs")
        paths = image_files(root)
        if not paths:
            raise ValueError(f"no images ({', '.join(IMAGE_EXTENSIONS)}) in texture folder {root}")
        images = []
        for p in paths:
            img = load_image(p).astype(np.float32) / 255.0
            s = MAX_SIDE / max(img.shape[:2])
            if s < 1:
                img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
            images.append(img)
        return cls(images, [p.name for p in paths])

    def patch(self, rng: np.random.Generator, h: int, w: int) -> np.ndarray:
        """An (h, w, 3) float32 window of a random photograph at a random scale, maybe mirrored."""
        img = self.images[int(rng.integers(len(self.images)))]
        ih, iw = img.shape[:2]
        scale = max(rng.uniform(0.4, 1.2), h / ih, w / iw)        # the window must fit inside
        sh, sw = max(h, int(np.ceil(ih * scale))), max(w, int(np.ceil(iw * scale)))
        img = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
        y, x = int(rng.integers(sh - h + 1)), int(rng.integers(sw - w + 1))
        out = img[y:y + h, x:x + w]
        if rng.random() < 0.5:
            out = out[:, ::-1]
        return np.ascontiguousarray(out, dtype=np.float32)


def copy_skimage_textures(folder: str | os.PathLike) -> list[Path]:
    """Copy `SKIMAGE_TEXTURES` from the installed scikit-image into `folder` (no download)."""
    try:
        import skimage.data
    except ImportError:
        raise ImportError("copy_skimage_textures needs scikit-image (its wheel holds the photographs): "
                          "pip install scikit-image") from None
    src = Path(skimage.data.__file__).parent
    dest = Path(folder)
    dest.mkdir(parents=True, exist_ok=True)
    missing = [n for n in SKIMAGE_TEXTURES if not (src / n).is_file()]
    if missing:
        raise FileNotFoundError(f"scikit-image at {src} lacks {', '.join(missing)}; install scikit-image 0.26 "
                                "or pass your own photographs to --textures")
    return [Path(shutil.copyfile(src / n, dest / n)) for n in SKIMAGE_TEXTURES]
