"""File formats of the stereo benchmarks: PFM, KITTI 16-bit PNG, images, region masks, ``calib.txt``.

Every reader names the file and the problem when a file is missing (:class:`FileNotFoundError`) or
malformed (a :class:`FileFormatError` subclass); every writer writes atomically.
"""

from .atomic import atomic_path, atomic_write_bytes, atomic_write_json, atomic_write_text
from .calib import Calib, format_calib, parse_calib, read_calib, scale_calib, write_calib
from .errors import (
    CalibFormatError,
    DisparityFormatError,
    FileFormatError,
    ImageFormatError,
    MaskFormatError,
    require_file,
)
from ._png import PngInfo, read_png_info
from .json_safe import jsonable
from .images import read_image, read_image_float, read_image_size, to_rgb8, write_image
from .masks import (
    NOCC_NONOCCLUDED,
    NOCC_OCCLUDED,
    NOCC_UNKNOWN,
    nocc_regions,
    read_binary_mask,
    read_nocc_mask,
    read_obj_map,
    read_reflective_mask,
    write_binary_mask,
    write_nocc_mask,
    write_obj_map,
)
from .pfm import encode_pfm, read_pfm, read_pfm_header, write_pfm
from .png16 import (
    decode_kitti_disparity,
    decode_kitti_prediction,
    encode_kitti_disparity,
    read_kitti_disparity,
    read_kitti_valid,
    read_png16,
    write_kitti_disparity,
    write_png16,
)

__all__ = [
    "FileFormatError", "DisparityFormatError", "ImageFormatError", "CalibFormatError", "MaskFormatError",
    "require_file",
    "atomic_path", "atomic_write_bytes", "atomic_write_text", "atomic_write_json",
    "read_pfm", "write_pfm", "encode_pfm", "read_pfm_header",
    "read_png16", "write_png16", "read_kitti_disparity", "read_kitti_valid", "decode_kitti_disparity", "decode_kitti_prediction",
    "encode_kitti_disparity",
    "write_kitti_disparity",
    "read_image", "read_image_float", "read_image_size", "write_image", "to_rgb8", "PngInfo", "read_png_info",
    "NOCC_NONOCCLUDED", "NOCC_OCCLUDED", "NOCC_UNKNOWN", "read_nocc_mask", "write_nocc_mask", "nocc_regions",
    "read_obj_map", "write_obj_map", "read_reflective_mask", "read_binary_mask", "write_binary_mask",
    "Calib", "read_calib", "parse_calib", "write_calib", "format_calib", "scale_calib",
]
