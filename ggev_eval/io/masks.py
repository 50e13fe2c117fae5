"""Region masks the benchmarks ship beside their ground truth.

* Middlebury / ETH3D ``mask0nocc.png``: 8-bit gray, 255 = non-occluded, 128 = occluded, 0 = no ground
  truth (MiddEval3 README; ETH3D uses the same convention).
* KITTI 2015 ``obj_map``: 8-bit gray object ids, 0 = background, >0 = foreground (dynamic) object.
* KITTI 2012 ``disp_refl_noc`` / ``disp_refl_occ``: 16-bit disparity maps whose valid (non-zero)
  pixels mark reflective / transparent surfaces.
* User masks: any PNG, a pixel belongs to the region iff it is non-zero.
"""

from __future__ import annotations

import os

import numpy as np

from ._png import decode_png, png_info, read_gray_png, read_png_bytes, write_png
from .errors import MaskFormatError

__all__ = [
    "NOCC_NONOCCLUDED",
    "NOCC_OCCLUDED",
    "NOCC_UNKNOWN",
    "read_nocc_mask",
    "write_nocc_mask",
    "nocc_regions",
    "read_obj_map",
    "write_obj_map",
    "read_reflective_mask",
    "read_binary_mask",
    "write_binary_mask",
]

NOCC_NONOCCLUDED = 255
NOCC_OCCLUDED = 128
NOCC_UNKNOWN = 0


def _check_nocc_values(mask: np.ndarray, path: str | os.PathLike[str]) -> None:
    counts = np.bincount(mask.ravel(), minlength=256)
    counts[[NOCC_UNKNOWN, NOCC_OCCLUDED, NOCC_NONOCCLUDED]] = 0
    bad = np.flatnonzero(counts)
    if bad.size:
        shown = ", ".join(f"{v} ({counts[v]} px)" for v in bad[:8]) + (" ..." if bad.size > 8 else "")
        raise MaskFormatError(path, f"occlusion mask holds values other than 0/128/255: {shown}")


def read_nocc_mask(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a ``mask0nocc.png`` as ``(H, W)`` uint8 with values checked to be in {0, 128, 255}.

    An 8-bit RGB(A) copy whose three colour channels are identical is accepted as the gray mask.
    """
    path, data = read_png_bytes(path)
    info = png_info(path, data, MaskFormatError)
    if info.bit_depth != 8 or info.colour_type not in (0, 2, 6):
        raise MaskFormatError(path, f"{info.description}, expected an 8-bit grayscale occlusion mask")
    mask = decode_png(path, data, info, MaskFormatError)
    if mask.ndim == 3:
        if not (np.array_equal(mask[..., 0], mask[..., 1]) and np.array_equal(mask[..., 0], mask[..., 2])):
            raise MaskFormatError(path, f"{info.description} with differing colour channels, expected an 8-bit "
                                        "grayscale occlusion mask")
        mask = np.ascontiguousarray(mask[..., 0])
    _check_nocc_values(mask, path)
    return mask


def write_nocc_mask(path: str | os.PathLike[str], mask: np.ndarray) -> None:
    """Write an ``(H, W)`` uint8 0/128/255 occlusion mask as 8-bit gray PNG, atomically."""
    mask = np.asarray(mask)
    if mask.ndim != 2 or mask.dtype != np.uint8:
        raise ValueError(f"write_nocc_mask({path}): expected an (H, W) uint8 array, got {mask.dtype} {mask.shape}")
    _check_nocc_values(mask, path)
    write_png(path, mask)


def nocc_regions(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split an occlusion mask into ``(noc, known)``: ``mask == 255`` and ``mask > 0``."""
    mask = np.asarray(mask)
    return mask == NOCC_NONOCCLUDED, mask > NOCC_UNKNOWN


def read_obj_map(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a KITTI 2015 ``obj_map`` PNG (8- or 16-bit gray ids) as a bool foreground mask (id > 0)."""
    return read_gray_png(path, MaskFormatError, depths=(8, 16), what="a KITTI object map") > 0


def write_obj_map(path: str | os.PathLike[str], object_ids: np.ndarray) -> None:
    """Write ``(H, W)`` object ids (0 = background, 1..255 = objects) as an 8-bit gray PNG, atomically."""
    object_ids = np.asarray(object_ids)
    if object_ids.ndim != 2 or not np.issubdtype(object_ids.dtype, np.integer):
        raise ValueError(f"write_obj_map({path}): expected (H, W) integer ids, got {object_ids.dtype} "
                         f"{object_ids.shape}")
    if object_ids.size and (object_ids.min() < 0 or object_ids.max() > 255):
        raise ValueError(f"write_obj_map({path}): ids must lie in 0..255, got {object_ids.min()}..{object_ids.max()}")
    write_png(path, object_ids.astype(np.uint8))


def read_reflective_mask(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a KITTI 2012 ``disp_refl_*`` 16-bit disparity map as a bool mask of its valid pixels."""
    values = read_gray_png(path, MaskFormatError, depths=(16,),
                           what="a KITTI 2012 reflective-region map (16-bit disparity)")
    return values > 0  # the devkit's valid rule: stored value != 0


def read_binary_mask(path: str | os.PathLike[str]) -> np.ndarray:
    """Read any PNG (gray/RGB/RGBA/palette, any depth) as a bool mask: True where a colour channel is
    non-zero (alpha is ignored)."""
    path, data = read_png_bytes(path)
    info = png_info(path, data, MaskFormatError)
    image = decode_png(path, data, info, MaskFormatError)
    if image.ndim == 2:
        return image != 0
    colour = image[..., :3] if image.shape[2] >= 3 else image[..., :1]
    return np.any(colour != 0, axis=2)


def write_binary_mask(path: str | os.PathLike[str], mask: np.ndarray) -> None:
    """Write an ``(H, W)`` bool mask as an 8-bit gray PNG (True = 255, False = 0), atomically."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"write_binary_mask({path}): expected an (H, W) mask, got shape {mask.shape}")
    write_png(path, np.where(mask.astype(bool), np.uint8(255), np.uint8(0)))
