"""The ground-truth cache: each sample's decoded KITTI ground truth, kept compact under ``$GGEV_CACHE``.

Scoring another method or checkpoint against the same ground truth is the common case (model selection,
sweeps, regressions), and decoding the KITTI PNGs (``disp_occ``, ``disp_noc``, ``obj_map`` / ``disp_refl_occ``)
is most of a cold KITTI run's CPU time (issue 14). So the first run stores what the metric engine needs of
each sample, and later runs, of any method and into any ``--out``, decode only their predictions.

What is stored, per sample: the valid mask as packed bits, the disparity of every valid pixel (the PNG's
``uint16`` value when ``d * 256`` is exactly one, else ``float32``) and each region (``noc``, ``fg``, ``bg``,
``reflective``) as packed bits (whole-frame: unpacking is ~20x faster than scattering bits of the valid
pixels, for ~30 KB more per region). That is exact: a non-zero disparity on an invalid pixel cannot be
written this way, so such a sample is not cached (it is decoded every time), never approximated.

Where and how it is keyed: ``<cache_dir()>/gt/<GT_CACHE_SCHEMA tag>/<dataset>/<kk>/<key>.gtc``, outside
every run folder (a run folder is bound to one method; ``--fresh`` never touches this one). ``key`` is
the sha256 of the schema, the dataset, the reader's ground-truth loader and the identity
(:func:`ggev_eval.io.identity.file_identity`: resolved path, size, ``mtime_ns``) of each file the
ground truth is decoded from, so a changed, moved or replaced file is a different key and is decoded
afresh. The entry repeats those identities and carries the sha256 of its payload: an entry that is
truncated, altered or not the one asked for is decoded again and rewritten, never trusted. Entries are
written atomically (:mod:`ggev_eval.io.atomic`). Only readers that declare ``gt_cache_files`` (the KITTI
ones) use it: a PFM ground truth is already a plain read.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import struct
import threading
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ggev_eval.datasets.base import GroundTruth, Sample
from ggev_eval.io.atomic import atomic_write_bytes
from ggev_eval.io.identity import file_identity

__all__ = ["GT_CACHE_SCHEMA", "GroundTruthCache", "default_root", "encode", "decode"]

#: Bumped on every change to what an entry holds or how it is keyed, and whenever a reader's ground-truth
#: semantics change (history in docs/results.md, "The ground-truth cache"); each version has its own folder.
GT_CACHE_SCHEMA = "ggev-eval/gt-cache/2"
_MAGIC = b"GGEVGTC\n"
_KITTI_SCALE = 256  # KITTI PNGs store d * 256 (devkit io_disp.h)


def default_root() -> Path:
    """``<cache_dir()>/gt``: beside the demo benchmarks under ``$GGEV_CACHE`` (default ``~/.cache/ggev-eval``)."""
    from ggev_eval.resources import cache_dir  # not ggev_eval.demo: its generator is no run's business

    return cache_dir() / "gt"


class DamagedEntry(Exception):
    """An entry that cannot be trusted (truncated, altered, another key's, another schema's)."""


# ------------------------------------------------------------------------------------------- format


def _packed(mask: np.ndarray) -> bytes:
    return np.packbits(mask.ravel()).tobytes()


def _unpacked(data, count: int) -> np.ndarray:
    bits = np.unpackbits(np.frombuffer(data, dtype=np.uint8), count=count)
    return bits.view(np.bool_)


def encode(gt: GroundTruth, header: dict[str, Any]) -> bytes | None:
    """One entry's bytes for ``gt`` (``header`` adds the key and identities), or ``None`` where the
    compact form could not reproduce ``gt`` exactly (then the sample is simply not cached)."""
    disparity, valid = np.asarray(gt.disparity), np.asarray(gt.valid)
    if disparity.dtype != np.float32 or valid.dtype != np.bool_ or disparity.ndim != 2 or valid.shape != disparity.shape:
        return None
    where = np.flatnonzero(valid)
    values = disparity.ravel()[where]
    bits = disparity.view(np.uint32)
    if np.count_nonzero(bits) != np.count_nonzero(values.view(np.uint32)):
        return None  # an invalid pixel holds something other than +0.0 (compared bitwise)
    regions = {}
    for name in sorted(gt.regions):
        region = np.asarray(gt.regions[name])
        if region.dtype != np.bool_ or region.shape != valid.shape:
            return None
        regions[name] = region
    with np.errstate(invalid="ignore", over="ignore"):  # NaN or out-of-range values fail the round trip below
        stored = (values * np.float32(_KITTI_SCALE)).astype(np.uint16)
    if np.array_equal((stored.astype(np.float32) * np.float32(1 / _KITTI_SCALE)).view(np.uint32), values.view(np.uint32)):
        value_kind, value_bytes = "uint16/256", stored.tobytes()
    else:
        value_kind, value_bytes = "float32", values.tobytes()
    parts = [_packed(valid), value_bytes] + [_packed(r) for r in regions.values()]
    payload = b"".join(parts)
    meta = {**header, "schema": GT_CACHE_SCHEMA, "shape": list(valid.shape), "count": int(values.size),
            "values": value_kind, "regions": list(regions), "sizes": [len(p) for p in parts],
            "sha256": hashlib.sha256(payload).hexdigest()}
    text = json.dumps(meta, sort_keys=True, separators=(",", ":")).encode()
    return _MAGIC + struct.pack("<I", len(text)) + text + payload


def decode(data: bytes, expect: dict[str, Any]) -> GroundTruth:
    """The :class:`GroundTruth` an entry holds; :class:`DamagedEntry` unless it is whole and is the
    entry ``expect`` (key and file identities) names."""
    if not data.startswith(_MAGIC) or len(data) < len(_MAGIC) + 4:
        raise DamagedEntry("not a ground-truth cache entry")
    (length,) = struct.unpack_from("<I", data, len(_MAGIC))
    start = len(_MAGIC) + 4
    try:
        meta = json.loads(data[start:start + length])
    except ValueError:
        raise DamagedEntry("unreadable header") from None
    if not isinstance(meta, dict) or meta.get("schema") != GT_CACHE_SCHEMA:
        raise DamagedEntry("another schema")
    if any(meta.get(k) != v for k, v in expect.items()):
        raise DamagedEntry("another key or other files")
    payload = memoryview(data)[start + length:]
    try:
        height, width = (int(n) for n in meta["shape"])
        count, sizes, names, kind = int(meta["count"]), [int(n) for n in meta["sizes"]], list(meta["regions"]), meta["values"]
    except (KeyError, TypeError, ValueError):
        raise DamagedEntry("incomplete header") from None
    if len(payload) != sum(sizes) or hashlib.sha256(payload).hexdigest() != meta.get("sha256"):
        raise DamagedEntry("payload does not match its sha256")
    pixels = height * width
    if len(sizes) != 2 + len(names) or sizes[0] != (pixels + 7) // 8:
        raise DamagedEntry("inconsistent sizes")
    offsets = np.cumsum([0] + sizes)
    chunk = [payload[offsets[i]:offsets[i + 1]] for i in range(len(sizes))]
    valid = _unpacked(chunk[0], pixels).reshape(height, width)
    where = np.flatnonzero(valid)  # scattering by index is ~4x faster than by a boolean mask
    if where.size != count:
        raise DamagedEntry("valid-pixel count differs")
    if kind == "uint16/256" and sizes[1] == 2 * count:
        values = np.frombuffer(chunk[1], dtype=np.uint16).astype(np.float32) * np.float32(1 / _KITTI_SCALE)
    elif kind == "float32" and sizes[1] == 4 * count:
        values = np.frombuffer(chunk[1], dtype=np.float32)
    else:
        raise DamagedEntry("inconsistent values")
    disparity = np.zeros((height, width), dtype=np.float32)
    disparity.ravel()[where] = values
    regions = {}
    for name, bits in zip(names, chunk[2:]):
        if len(bits) != (pixels + 7) // 8:
            raise DamagedEntry(f"inconsistent region {name!r}")
        regions[name] = _unpacked(bits, pixels).reshape(height, width)
    return GroundTruth(disparity=disparity, valid=valid, regions=regions)


# -------------------------------------------------------------------------------------------- cache


@dataclass
class GroundTruthCache:
    """Ground truth of the readers that declare ``gt_cache_files``, cached under ``root``.

    State: where it lives and what it did in this run (``hits``: taken from the cache; ``stored``:
    decoded and written; ``damaged``: an entry was there but not trusted, so decoded and rewritten;
    ``uncached``: not representable, decoded only), counted across worker threads.
    """

    root: Path = field(default_factory=default_root)
    hits: int = 0
    stored: int = 0
    damaged: int = 0
    uncached: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def bind(self, sample: Sample, files: Sequence[str]) -> Sample:
        """``sample`` whose ``load_gt`` goes through this cache; the ground truth is decoded from
        ``sample.paths[key]`` for each key of ``files`` (the reader's ``gt_cache_files``)."""
        if not sample.has_gt or not files or any(key not in sample.paths for key in files):
            return sample  # nothing to key it on (a sample built in code): decoded as it is
        return dataclasses.replace(sample, _load_gt=partial(self._load, sample, tuple(files), sample._load_gt))

    def counts(self) -> dict[str, int]:
        return {"hits": self.hits, "stored": self.stored, "damaged": self.damaged, "uncached": self.uncached}

    def _count(self, what: str) -> None:
        with self._lock:
            setattr(self, what, getattr(self, what) + 1)

    def _load(self, sample: Sample, files: tuple[str, ...], load: Callable[[], GroundTruth]) -> GroundTruth:
        identities = {key: file_identity(sample.paths[key]) for key in files}
        loader = getattr(load, "func", load)
        spec = {"schema": GT_CACHE_SCHEMA, "dataset": sample.dataset,
                "loader": f"{getattr(loader, '__module__', '')}.{getattr(loader, '__qualname__', repr(loader))}",
                "files": identities}
        key = hashlib.sha256(json.dumps(spec, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
        path = self.root / GT_CACHE_SCHEMA.rsplit("/", 1)[-1] / sample.dataset / key[:2] / f"{key}.gtc"
        expect = {"key": key, "files": identities}
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            data = None
        except OSError:  # unreadable: decode instead (the cache is an optimisation, never a requirement)
            data = b""
        if data is not None:
            try:
                gt = decode(data, expect)
            except DamagedEntry:
                self._count("damaged")
            else:
                self._count("hits")
                return gt
        gt = load()
        entry = encode(gt, {**expect, "sample": sample.id})
        if entry is None or not _unchanged(identities):
            # Not representable, or a file changed while it was decoded (the entry would carry the wrong key).
            self._count("uncached")
            return gt
        try:
            atomic_write_bytes(path, entry)
        except OSError:  # a full or read-only cache folder costs speed, never a result
            self._count("uncached")
            return gt
        if data is None:
            self._count("stored")
        return gt


def _unchanged(identities: dict[str, dict[str, Any]]) -> bool:
    """Whether every file still has the size and ``mtime_ns`` it had (its resolved path, one ``stat``)."""
    for identity in identities.values():
        try:
            info = os.stat(identity["path"])
        except OSError:
            return False
        if info.st_size != identity["size"] or info.st_mtime_ns != identity["mtime_ns"]:
            return False
    return True


def entry_files(root: Path | None = None) -> list[Path]:
    """Every entry of the current schema under ``root`` (default :func:`default_root`)."""
    base = (root or default_root()) / GT_CACHE_SCHEMA.rsplit("/", 1)[-1]
    return sorted(base.rglob("*.gtc")) if base.is_dir() else []
