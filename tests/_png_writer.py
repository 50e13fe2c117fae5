"""A tiny PNG writer for the decoder tests: every filter type per row, Adam7 interlace, IDAT split into several
chunks, extra chunks and damaged bytes, so a test can build any flavour no library writer would choose.

Filtering uses the original samples (as the PNG specification defines it), so it is whole-row numpy work.
"""

from __future__ import annotations

import struct
import zlib
from typing import Iterable, Sequence

import numpy as np

SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: (first row, first column, row step, column step) of the seven Adam7 passes.
ADAM7 = ((0, 0, 8, 8), (0, 4, 8, 8), (4, 0, 8, 4), (0, 2, 4, 4), (2, 0, 4, 2), (0, 1, 2, 2), (1, 0, 2, 1))


def chunk(kind: bytes, body: bytes, *, crc: int | None = None) -> bytes:
    """One chunk; ``crc`` overrides the correct checksum (a damaged chunk)."""
    value = zlib.crc32(kind + body) if crc is None else crc
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", value & 0xFFFFFFFF)


def _paeth(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    p = a + b - c
    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
    return np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))


def filter_rows(rows: np.ndarray, kinds: Sequence[int], bpp: int) -> bytes:
    """Filter (H, stride) uint8 ``rows`` with one PNG filter type per row; the filter byte leads each row."""
    out = []
    previous = np.zeros(rows.shape[1], np.int32)
    for row, kind in zip(rows.astype(np.int32), kinds):
        left = np.concatenate([np.zeros(bpp, np.int32), row[:-bpp]])
        upper_left = np.concatenate([np.zeros(bpp, np.int32), previous[:-bpp]])
        predictor = {0: 0, 1: left, 2: previous, 3: (left + previous) // 2,
                     4: _paeth(left, previous, upper_left)}[kind]
        out.append(bytes([kind]) + ((row - predictor) % 256).astype(np.uint8).tobytes())
        previous = row
    return b"".join(out)


def _rows(samples: np.ndarray) -> np.ndarray:
    """(H, W[, C]) samples as (H, stride) big-endian bytes."""
    height = samples.shape[0]
    wide = samples.dtype == np.uint16
    return np.ascontiguousarray(samples.astype(">u2" if wide else np.uint8)).reshape(height, -1).view(np.uint8)


def raw_stream(samples: np.ndarray, filters: int | Sequence[int] | None = None, *, interlace: bool = False,
               seed: int = 0) -> bytes:
    """The filtered scanlines of ``samples``: ``filters`` one type for all rows, one per row, or ``None`` (a
    random type 0..4 per row); interlaced images filter each Adam7 pass on its own."""
    channels = 1 if samples.ndim == 2 else samples.shape[2]
    bpp = channels * samples.dtype.itemsize
    rng = np.random.default_rng(seed)
    images = [samples[y::dy, x::dx] for y, x, dy, dx in ADAM7] if interlace else [samples]
    out = []
    for image in images:
        if image.shape[0] == 0 or image.shape[1] == 0:
            continue  # an empty pass has no scanlines
        height = image.shape[0]
        if filters is None:
            kinds: Sequence[int] = rng.integers(0, 5, height).tolist()
        elif isinstance(filters, int):
            kinds = [filters] * height
        else:
            kinds = list(filters)
        out.append(filter_rows(_rows(image), kinds, bpp))
    return b"".join(out)


def png(samples: np.ndarray, colour_type: int = 0, *, filters: int | Sequence[int] | None = 1,
        interlace: bool = False, idat_size: int | None = None, before: Iterable[bytes] = (),
        after: Iterable[bytes] = (), level: int = 6, stream: bytes | None = None, palette: bytes | None = None) -> bytes:
    """A whole PNG file of ``samples`` ((H, W) or (H, W, C), uint8 or uint16).

    ``idat_size`` splits the zlib stream into IDAT chunks of that many bytes; ``before``/``after`` are whole
    chunks (see :func:`chunk`) placed before the first and after the last IDAT; ``stream`` replaces the
    compressed data (a damaged or padded stream).
    """
    height, width = samples.shape[:2]
    depth = 16 if samples.dtype == np.uint16 else 8
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour_type, 0, 0, int(interlace))
    if stream is None:
        stream = zlib.compress(raw_stream(samples, filters, interlace=interlace), level)
    size = idat_size or max(1, len(stream))
    idats = [chunk(b"IDAT", stream[i:i + size]) for i in range(0, len(stream), size)] or [chunk(b"IDAT", b"")]
    head = chunk(b"PLTE", palette) if palette is not None else b""
    return (SIGNATURE + chunk(b"IHDR", ihdr) + head + b"".join(before) + b"".join(idats) + b"".join(after)
            + chunk(b"IEND", b""))
