"""PNG decoders on KITTI-sized frames: OpenCV, ``ggev_eval.io``'s readers (its fast greyscale decoder,
``ggev_eval.io.pngdecode``, with OpenCV for the files it declines), Pillow, and libspng / libpng+zlib-ng from PyPI
(``pyspng``, ``imagecodecs``) when installed.

Speed: the median over ``--rounds`` of the per-file CPU time of decoding every ``disp_occ_0`` (16-bit), ``obj_map``
(8-bit) and prediction (16-bit) PNG of the frames (``kitti_frames.py OUT N``), from bytes already in memory, on
one thread. Correctness: every flavour a KITTI reader meets, written here byte by byte (so no encoder's choice
hides a difference): 16-bit grey (disparity maps), 16-bit grey + alpha, 8-bit grey and 8-bit palette
(``obj_map``). A decoder is *identical* on a flavour when it returns the stored samples unchanged: the grey
values (with the alpha plane as a second channel for grey + alpha) or the palette indices, in the PNG's own
dtype. OpenCV expands palette and grey + alpha to BGR(A), which is why ``ggev_eval.io`` accepts neither for a
disparity map or object map.

A decoder replaces OpenCV only if it is identical on every flavour the readers accept (16-bit and 8-bit grey)
and at least ``--win`` (default 1.25x) faster on the 16-bit frames; the script prints the verdict.

Usage::

    python benchmarks/png_decoders.py --data /tmp/frames            # a folder kitti_frames.py wrote
    python benchmarks/png_decoders.py --generator /path/to/kitti_frames.py --frames 50
"""

from __future__ import annotations

import argparse
import io
import statistics
import struct
import sys
import tempfile
import time
import zlib
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from ggev_eval.io.pngdecode import INFLATE, decode_gray
from scoring_speed import frame_arguments, frames_folder  # the same frame options (this folder is on sys.path)

Decoder = Callable[[bytes], np.ndarray]


def decoders() -> dict[str, Decoder]:
    """Every decoder importable here, by name."""
    def opencv(data: bytes) -> np.ndarray:
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)

    def readers(data: bytes) -> np.ndarray:  # what ggev_eval.io._png.decode_png does
        image = decode_gray(data)
        return opencv(data) if image is None else image

    found: dict[str, Decoder] = {"opencv": opencv, f"ggev_eval.io ({INFLATE})": readers}
    try:
        from PIL import Image

        found["pillow"] = lambda data: np.asarray(Image.open(io.BytesIO(data)))
    except ImportError:
        pass
    try:
        import pyspng

        found["pyspng"] = lambda data: pyspng.load(data)
    except ImportError:
        pass
    try:
        import imagecodecs

        if imagecodecs.PNG.available:
            found["imagecodecs.png"] = imagecodecs.png_decode
        if getattr(imagecodecs, "SPNG", None) is not None and imagecodecs.SPNG.available:
            found["imagecodecs.spng"] = imagecodecs.spng_decode
    except ImportError:
        pass
    return found


# ------------------------------------------------------------------------------------------ flavours

def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def png_bytes(samples: np.ndarray, colour_type: int, palette: np.ndarray | None = None) -> bytes:
    """A PNG of ``samples`` ((H, W) or (H, W, C), uint8 or uint16) written directly: filter 0, zlib level 6."""
    height, width = samples.shape[:2]
    depth = 16 if samples.dtype == np.uint16 else 8
    rows = samples.astype(">u2" if depth == 16 else np.uint8).reshape(height, -1).view(np.uint8)
    raw = np.concatenate([np.zeros((height, 1), np.uint8), rows], axis=1).tobytes()
    out = b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, depth, colour_type, 0, 0, 0))
    if palette is not None:
        out += _chunk(b"PLTE", palette.astype(np.uint8).tobytes())
    return out + _chunk(b"IDAT", zlib.compress(raw, 6)) + _chunk(b"IEND", b"")


def flavours(disparity: np.ndarray, objects: np.ndarray) -> dict[str, tuple[bytes, np.ndarray, bool]]:
    """name -> (PNG bytes, the stored samples, whether the readers accept the flavour)."""
    alpha = np.where(disparity > 0, 65535, 0).astype(np.uint16)
    palette = np.random.default_rng(0).integers(1, 256, (256, 3))
    palette[0] = 0  # background black, as an object map's id 0
    return {
        "16-bit grey": (png_bytes(disparity, 0), disparity, True),
        "16-bit grey+alpha": (png_bytes(np.stack([disparity, alpha], axis=2), 4), np.stack([disparity, alpha], axis=2),
                              False),
        "8-bit grey": (png_bytes(objects, 0), objects, True),
        "8-bit palette": (png_bytes(objects, 3, palette), objects, False),
    }


def check(decode: Decoder, data: bytes, expected: np.ndarray) -> str:
    try:
        got = np.asarray(decode(data))
    except Exception as error:  # a decoder that refuses a flavour
        return f"error ({type(error).__name__})"
    if got.dtype == expected.dtype and got.shape == expected.shape and np.array_equal(got, expected):
        return "identical"
    return f"differs ({got.dtype} {'x'.join(map(str, got.shape))})"


def cpu_per_file(decode: Decoder, blobs: list[bytes], rounds: int) -> float:
    """Median over rounds of the per-file CPU seconds (process time, one thread); NaN if it cannot decode them."""
    times = []
    for _ in range(rounds):
        start = time.process_time()
        try:
            for data in blobs:
                decode(data)
        except Exception:  # a decoder that refuses the flavour (imagecodecs.spng on 16-bit grey)
            return float("nan")
        times.append((time.process_time() - start) / len(blobs))
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    frame_arguments(parser, 50, "decode")
    parser.add_argument("--win", type=float, default=1.25, help="speed-up over OpenCV needed to adopt (default 1.25)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="ggev-png-") as tmp:
        data = frames_folder(parser, args, Path(tmp))
        training = data / "dataset" / "kitti2015" / "training"
        sets = {name: [p.read_bytes() for p in sorted(folder.glob("*_10.png"))[: args.frames]]
                for name, folder in (("disp_occ_0", training / "disp_occ_0"), ("obj_map", training / "obj_map"),
                                     ("pred", data / "pred"))}
        if not sets["disp_occ_0"]:
            parser.error(f"{training}/disp_occ_0 holds no *_10.png")
        reference = decoders()["opencv"]
        cases = flavours(reference(sets["disp_occ_0"][0]), reference(sets["obj_map"][0]))
        found = decoders()
        print(f"{len(sets['disp_occ_0'])} frames 1242x375; CPU ms per file, median of {args.rounds} rounds")
        header = f"{'decoder':18s}" + "".join(f"{name:>12s}" for name in sets) + "  " + " | ".join(cases)
        print(header)
        speed: dict[str, float] = {}
        verdicts: dict[str, dict[str, str]] = {}
        for name, decode in found.items():
            ms = {s: 1000 * cpu_per_file(decode, blobs, args.rounds) for s, blobs in sets.items()}
            speed[name] = ms["disp_occ_0"] + ms["pred"]
            verdicts[name] = {flavour: check(decode, blob, expected) for flavour, (blob, expected, _) in cases.items()}
            print(f"{name:18s}" + "".join(f"{v:12.2f}" for v in ms.values()) + "  "
                  + " | ".join(verdicts[name].values()))
        accepted = [flavour for flavour, (_, _, ok) in cases.items() if ok]
        best = None
        for name in found:
            if name == "opencv" or any(verdicts[name][f] != "identical" for f in accepted):
                continue
            gain = speed["opencv"] / speed[name]
            if gain == gain and gain >= args.win and (best is None or gain > best[1]):
                best = (name, gain)
        taken = {name: sum(decode_gray(data) is not None for data in blobs) for name, blobs in sets.items()}
        print("files the fast greyscale decoder takes (the rest go to OpenCV): "
              + ", ".join(f"{name} {count}/{len(sets[name])}" for name, count in taken.items()))
        print(f"flavours the readers accept: {', '.join(accepted)}")
        if best is None:
            print(f"verdict: keep OpenCV (no decoder identical on {', '.join(accepted)} and >= {args.win:g}x faster on "
                  f"the 16-bit frames)")
        else:
            print(f"verdict: {best[0]} is {best[1]:.2f}x faster on the 16-bit frames and identical where it matters")
        return 0


if __name__ == "__main__":
    sys.exit(main())
