"""Files in and out: images (`images`), disparity maps (`disparity_files`), atomic writes (`atomic`),
the cache home (`cache`), pairs by name (`stems`, `pairing`), a pair in one value range
(`stereo_input`) and output files checked before work (`targets`).

The image, disparity and atomic-write functions are also importable from here
(``litematch_sdk.io.load_image``): images come back as float32 HxWx3 RGB in 0..255, the model's input
convention (`litematch_sdk.core.config.INPUT_RANGE`); disparity maps are float32 HxW in positive
pixels, with a separate boolean validity mask.
"""
from __future__ import annotations

from .atomic import PathLike, atomic_path, atomic_write, temp_path
from .disparity_files import (
    DISPARITY_EXTENSIONS,
    KITTI_SCALE,
    read_disparity,
    read_kitti_disparity,
    read_npy,
    read_pfm,
    write_disparity,
    write_kitti_disparity,
    write_pfm,
)
from .images import (
    DTYPE_RANGES,
    IMAGE_DTYPES,
    RANGE_TOLERANCE,
    SAVE_FORMATS,
    ImageError,
    ValueRange,
    check_range,
    guess_range,
    load_image,
    read_array,
    save_image,
    to_rgb255,
)

__all__ = ["DISPARITY_EXTENSIONS", "DTYPE_RANGES", "IMAGE_DTYPES", "KITTI_SCALE", "RANGE_TOLERANCE", "SAVE_FORMATS",
           "ImageError", "PathLike", "ValueRange", "atomic_path", "atomic_write", "check_range", "guess_range",
           "load_image", "read_array", "read_disparity", "read_kitti_disparity", "read_npy", "read_pfm", "save_image",
           "temp_path", "to_rgb255", "write_disparity", "write_kitti_disparity", "write_pfm"]
