"""A fast decoder for the PNGs the benchmark readers meet most, exact or not at all.

:func:`decode_gray` handles 8- and 16-bit greyscale, non-interlaced PNGs whose rows use the filter types
None, Sub and Up (what OpenCV's writer, hence every KITTI file ``ggev_eval.io`` writes, produces). For such
a file it returns the array ``cv2.imdecode(data, cv2.IMREAD_UNCHANGED)`` returns (same dtype, shape and
values); for anything else it returns ``None`` and the caller decodes with OpenCV, which then gives
today's array or today's error. "Anything else" is deliberately broad: another colour type, depth or
interlace, an Average or Paeth row (those are sequential per pixel), a chunk other than IHDR/IDAT/IEND
and a few informational ones, a CRC error on IHDR or IDAT, any zlib error, a stream that does not end
exactly at the image's last byte, a missing IEND. So no damaged file decodes here that libpng rejects.

Where the time goes (1242x375 16-bit frame, one thread): inflating the IDAT stream is most of it, so it
uses ISA-L (``python-isal``) when installed, about 1.5-1.9x faster than zlib here, zlib otherwise. Sub
rows are undone by a mod-256 prefix sum: the pixel rows are transposed (OpenCV, 2-byte pixels as one
``uint16``) so each output column is one contiguous lane of bytes, then a blocked scan adds whole slabs
(about 2 sqrt(W) numpy calls in all, no per-pixel loop) and the result is transposed back. Up rows are the
same prefix sum down the rows, per run of consecutive Up rows.
"""

from __future__ import annotations

import math
import struct
import zlib

import cv2
import numpy as np

try:  # ISA-L's inflate: the same stream format and checks as zlib, faster
    from isal import isal_zlib as _inflate_module
except ImportError:  # pragma: no cover - python-isal is a declared dependency, zlib stays the fallback
    _inflate_module = zlib  # type: ignore[assignment]

__all__ = ["decode_gray", "INFLATE"]

#: Which inflate implementation decodes the IDAT stream ("isal" or "zlib").
INFLATE = "isal" if _inflate_module is not zlib else "zlib"

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_HEAD = struct.Struct(">I4s")
_U32 = struct.Struct(">I")
#: Informational chunks libpng reads without changing the samples (checked against OpenCV in the tests);
#: any other chunk besides IHDR/IDAT/IEND sends the file to OpenCV.
_SKIPPED = frozenset({b"tEXt", b"zTXt", b"iTXt", b"tIME", b"pHYs"})
#: Larger images go to OpenCV (well inside libpng's and OpenCV's own size limits, whose errors apply there).
_MAX_SIDE = 1 << 16
_MAX_PIXELS = 1 << 26
_crc32 = getattr(_inflate_module, "crc32", zlib.crc32)
_IHDR_CRC, _IDAT_CRC = _crc32(b"IHDR"), _crc32(b"IDAT")  # a chunk's CRC covers its type, then its body


def decode_gray(data: bytes) -> np.ndarray | None:
    """The samples of the greyscale PNG ``data`` as ``cv2.imdecode(..., IMREAD_UNCHANGED)`` gives them
    ((H, W) ``uint8`` or native-order ``uint16``), or ``None`` when the file is outside what this decoder
    handles (see the module docstring); it never raises for a malformed file."""
    layout = _layout(data)
    if layout is None:
        return None
    width, height, depth, parts = layout
    stride = width * depth // 8
    raw = _inflate(parts, height * (stride + 1))
    if raw is None:
        return None
    rows = raw.reshape(height, stride + 1)
    kinds = rows[:, 0]
    if int(kinds.max()) > 2:
        return None  # Average/Paeth: sequential per pixel; > 4: invalid (OpenCV reports it)
    # One copy drops the filter bytes (rows are 1 + stride long: unaligned for 16-bit samples); the
    # filters are undone there, then the 16-bit samples are byte-swapped from aligned memory (a swap
    # from the unaligned rows measured 6x slower)
    pixels = rows[:, 1:].copy()
    _unfilter(pixels, kinds, depth // 8)
    return pixels if depth == 8 else pixels.view(">u2").astype(np.uint16)


def _layout(data: bytes) -> tuple[int, int, int, list[memoryview]] | None:
    """``(width, height, depth, IDAT bodies)`` of a greyscale 8/16-bit non-interlaced PNG whose chunks
    are all well formed, or ``None``."""
    size = len(data)
    if size < 8 + 25 + 12 or data[:8] != _SIGNATURE:
        return None
    length, kind = _HEAD.unpack_from(data, 8)
    if kind != b"IHDR" or length != 13 or _crc32(data[16:29], _IHDR_CRC) != _U32.unpack_from(data, 29)[0]:
        return None
    width, height, depth, colour, compression, filtering, interlace = struct.unpack_from(">IIBBBBB", data, 16)
    if (colour != 0 or depth not in (8, 16) or compression or filtering or interlace
            or not 0 < width <= _MAX_SIDE or not 0 < height <= _MAX_SIDE or width * height > _MAX_PIXELS):
        return None
    view = memoryview(data)
    parts: list[memoryview] = []
    state = 0  # 0: before the IDAT chunks, 1: in them, 2: after them
    position = 33
    while True:
        if position + 12 > size:
            return None  # no IEND
        length, kind = _HEAD.unpack_from(data, position)
        body = position + 8
        end = body + length
        if end + 4 > size:
            return None
        if kind == b"IDAT":
            if state == 2 or _crc32(view[body:end], _IDAT_CRC) != _U32.unpack_from(data, end)[0]:
                return None  # IDAT after another chunk ended them, or damaged
            parts.append(view[body:end])
            state = 1
        elif kind == b"IEND":
            if state == 0 or length:
                return None
            break
        elif kind in _SKIPPED:
            state = 2 if state else 0
        else:
            return None
        position = end + 4
    return width, height, depth, parts


def _inflate(parts: list[memoryview], expected: int) -> np.ndarray | None:
    """The zlib stream made of the IDAT ``parts``, inflated; ``None`` unless it is intact and holds exactly
    ``expected`` bytes and nothing after its end."""
    inflater = _inflate_module.decompressobj()
    try:
        raw = inflater.decompress(parts[0] if len(parts) == 1 else b"".join(parts), expected + 1)
    except _inflate_module.error:  # a damaged stream (bad data, adler32): OpenCV reports it
        return None
    if len(raw) != expected or not inflater.eof or inflater.unused_data or inflater.unconsumed_tail:
        return None  # too little/too much image data or a stream that does not end: libpng's call
    return np.frombuffer(raw, np.uint8)


def _unfilter(pixels: np.ndarray, kinds: np.ndarray, bpp: int) -> None:
    """Undo None/Sub/Up filtering of (H, stride) ``pixels`` in place, given each row's filter type (0-2)."""
    sub = kinds == 1
    if sub.all():
        _undo_sub(pixels, bpp)
    elif sub.any():
        chosen = pixels[sub]
        _undo_sub(chosen, bpp)
        pixels[sub] = chosen
    up = kinds == 2
    if up.any():
        # Runs of consecutive Up rows: each run is a prefix sum down the rows, seeded with the final
        # row above it (no row above the first: zeros).
        edges = np.diff(np.concatenate(([0], up.view(np.int8), [0])))
        for start, stop in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
            _prefix_rows(pixels[max(start - 1, 0):stop])


def _undo_sub(pixels: np.ndarray, bpp: int) -> None:
    """Undo Sub filtering of every row of C-contiguous (n, stride) ``pixels`` in place (``bpp`` 1 or 2)."""
    lanes = pixels.view(np.uint16 if bpp == 2 else np.uint8)  # one element per pixel
    count, width = lanes.shape
    size = _group_size(width)
    # (width, n): pixel x of every row is one contiguous slab; rows past ``width`` pad the scan to whole
    # groups (whatever they hold only flows into later padding rows)
    padded = -(-width // size) * size
    scan = np.empty((padded, count), lanes.dtype)
    columns = scan[:width]
    cv2.transpose(lanes, columns)  # OpenCV writes into a destination of the right size and type
    _prefix_rows(scan.view(np.uint8), size)
    cv2.transpose(columns, lanes)


def _group_size(count: int) -> int:
    """``ceil(sqrt(count))``: the group size of the blocked scan (fewest slab additions)."""
    return math.isqrt(count - 1) + 1 if count > 1 else 1


def _prefix_rows(block: np.ndarray, size: int | None = None) -> None:
    """In place, ``block[i] = block[0] + ... + block[i]`` (mod 256) for a C-contiguous (N, L) ``uint8`` array.

    A blocked scan: the rows are grouped into ``b`` groups of ``size`` (default ``ceil(sqrt(N))``); scan
    inside every group at once (``size - 1`` slab additions), scan the groups' last rows (``b - 1``), add each
    group's offset (one), then the rows after the last whole group one by one.
    """
    count = block.shape[0]
    size = size or _group_size(count)
    groups = count // size
    if groups < 2 or size < 2:
        for i in range(1, count):
            np.add(block[i], block[i - 1], out=block[i])
        return
    body = block[:groups * size].reshape(groups, size, -1)
    for j in range(1, size):
        np.add(body[:, j], body[:, j - 1], out=body[:, j])
    last = body[:, -1]
    for i in range(1, groups):
        np.add(last[i], last[i - 1], out=last[i])
    np.add(body[1:, :-1], last[:-1, None], out=body[1:, :-1])
    for i in range(groups * size, count):
        np.add(block[i], block[i - 1], out=block[i])
