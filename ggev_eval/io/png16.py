"""KITTI 16-bit PNG disparity maps (KITTI 2012/2015 stereo devkit, ``io_disp.h``).

A disparity map is a single-channel 16-bit PNG; pixel value ``v`` means disparity ``v / 256`` and
``v == 0`` means "no ground truth / no estimate". KITTI 2012 ``disp_refl_*`` files and user masks
stored as disparity maps follow the same rule.
"""

from __future__ import annotations

import os

import numpy as np

from ._png import read_gray_png, write_png
from .errors import DisparityFormatError

__all__ = [
    "read_png16",
    "write_png16",
    "read_kitti_disparity",
    "read_kitti_valid",
    "decode_kitti_disparity",
    "decode_kitti_prediction",
    "encode_kitti_disparity",
    "write_kitti_disparity",
]


def read_png16(path: str | os.PathLike[str], data: bytes | None = None) -> np.ndarray:
    """Read a 16-bit single-channel PNG as ``(H, W)`` uint16 (from ``data``, its bytes, when already read).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        DisparityFormatError: not a PNG, not 16-bit, or not single-channel (an 8-bit or RGB file is
            never silently rescaled: it is the wrong file).
    """
    return read_gray_png(path, DisparityFormatError, depths=(16,), what="a KITTI 16-bit disparity map", data=data)


def write_png16(path: str | os.PathLike[str], values: np.ndarray) -> None:
    """Write an ``(H, W)`` uint16 array as a 16-bit grayscale PNG, atomically."""
    values = np.asarray(values)
    if values.ndim != 2 or values.dtype != np.uint16:
        raise ValueError(f"write_png16({path}): expected an (H, W) uint16 array, got {values.dtype} {values.shape}")
    write_png(path, values)


def decode_kitti_disparity(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Decode stored uint16 values (devkit ``readDisparityMap``): ``(value / 256, value > 0)``.

    Invalid pixels get disparity ``0`` in the returned float32 map; use the mask, not the value.
    """
    values = np.asarray(values)
    if values.dtype != np.uint16:
        raise ValueError(f"decode_kitti_disparity: expected uint16 values, got {values.dtype}")
    disparity = values.astype(np.float32)
    disparity *= np.float32(1 / 256)  # exact: power of two
    return disparity, values > 0


def decode_kitti_prediction(values: np.ndarray) -> np.ndarray:
    """A predicted disparity map from stored uint16 values: ``value / 256`` as float32, ``+inf`` where the
    method gave no estimate (value 0), which every invalid-prediction rule of the metric engine treats as
    invalid. The same numbers as :func:`decode_kitti_disparity` with its invalid pixels set to ``+inf``,
    without the mask.
    """
    values = np.asarray(values)
    if values.dtype != np.uint16:
        raise ValueError(f"decode_kitti_prediction: expected uint16 values, got {values.dtype}")
    disparity = values.astype(np.float32)
    disparity *= np.float32(1 / 256)  # exact: power of two
    np.copyto(disparity, np.float32(np.inf), where=values == 0)
    return disparity


def encode_kitti_disparity(disparity: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Encode a disparity map the way the devkit's ``writeDisparityMap`` stores it.

    A pixel is written as valid iff ``valid`` (when given) is true there, the disparity is finite and
    ``d >= 0`` (the devkit's invalid value is ``-1``). Valid pixels store ``max(d * 256, 1)``
    truncated towards zero (the devkit's ``(uint16_t)`` cast, not rounding) and clamped to 65535 (as
    the Robust Vision Challenge devkit does; a C++ cast would overflow); so a valid ``d = 0`` survives
    as ``1/256``. Invalid pixels store 0.

    >>> encode_kitti_disparity(np.array([[0.0, 1.999, 300.0, -1.0]])).tolist()
    [[1, 511, 65535, 0]]
    """
    disparity = np.asarray(disparity, dtype=np.float64)  # the devkit computes d * 256.0 in double
    if disparity.ndim != 2:
        raise ValueError(f"encode_kitti_disparity: expected an (H, W) disparity map, got shape {disparity.shape}")
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(disparity) & (disparity >= 0)
    if valid is not None:
        valid = np.asarray(valid)
        if valid.shape != disparity.shape:
            raise ValueError(f"encode_kitti_disparity: valid mask {valid.shape} does not match disparity "
                             f"{disparity.shape}")
        keep &= valid.astype(bool)
    scaled = np.clip(np.where(keep, disparity, 0.0) * 256.0, 1.0, 65535.0)
    return np.where(keep, np.trunc(scaled), 0).astype(np.uint16)


def read_kitti_disparity(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI disparity PNG: float32 ``(H, W)`` disparity and bool ``(H, W)`` valid mask."""
    return decode_kitti_disparity(read_png16(path))


def read_kitti_valid(path: str | os.PathLike[str]) -> np.ndarray:
    """Only the valid mask of a KITTI disparity PNG (``value > 0``, as :func:`read_kitti_disparity` gives it),
    for a map whose disparities are not used (``disp_noc``: its region)."""
    return read_png16(path) > 0


def write_kitti_disparity(path: str | os.PathLike[str], disparity: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write a disparity map as a KITTI 16-bit PNG (see :func:`encode_kitti_disparity`), atomically."""
    write_png16(path, encode_kitti_disparity(disparity, valid))
