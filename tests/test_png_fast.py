"""The fast greyscale PNG decoder (``ggev_eval.io.pngdecode``) against OpenCV, array for array, on every
flavour: library writers (OpenCV, Pillow), and hand-written files with every filter type, Adam7 interlace,
several IDAT chunks, odd sizes, extra chunks and damage. Where the fast path declines a file the readers
fall back to OpenCV, so arrays and errors stay OpenCV's."""

from __future__ import annotations

import pickle
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from _png_writer import chunk, png, raw_stream
from ggev_eval import io
from ggev_eval.io import pngdecode
from ggev_eval.io._png import decode_png, png_info
from ggev_eval.methods.folder import FolderMethod

RNG = np.random.default_rng(14)
SIZES = [(1, 1), (1, 7), (6, 1), (7, 11), (5, 9), (33, 17), (40, 64)]


def _image(shape, dtype, smooth: bool = False) -> np.ndarray:
    top = 65536 if dtype == np.uint16 else 256
    if smooth:  # what real maps look like: runs of equal values, so Sub/Up rows matter
        return np.repeat(RNG.integers(0, top, (shape[0], 1)), shape[1], axis=1).astype(dtype)
    return RNG.integers(0, top, shape).astype(dtype)


def _opencv(data: bytes) -> np.ndarray | None:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def _read(data: bytes) -> np.ndarray:
    """What the readers decode: the fast path when it takes the file, OpenCV otherwise."""
    path = Path("x.png")
    return decode_png(path, data, png_info(path, data, io.DisparityFormatError), io.DisparityFormatError)


def _same(got: np.ndarray, want: np.ndarray) -> None:
    assert got.dtype == want.dtype and got.shape == want.shape
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("shape", SIZES)
@pytest.mark.parametrize("filters", [0, 1, 2, "mixed 0-2"])
def test_fast_path_equals_opencv(dtype, shape, filters):
    image = _image(shape, dtype, smooth=shape[0] % 2 == 1)
    kinds = RNG.integers(0, 3, shape[0]).tolist() if filters == "mixed 0-2" else filters
    for idat_size in (None, 1, 7):
        data = png(image, filters=kinds, idat_size=idat_size)
        fast = pngdecode.decode_gray(data)
        assert fast is not None, "None/Sub/Up rows of a plain greyscale file take the fast path"
        _same(fast, _opencv(data))
        _same(fast, image)
        _same(_read(data), image)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("case", ["average", "paeth", "mixed 0-4", "interlaced", "interlaced mixed"])
def test_declined_files_fall_back_to_opencv(dtype, case):
    for shape in SIZES:
        image = _image(shape, dtype)
        if case.startswith("interlaced"):
            data = png(image, filters=None if "mixed" in case else 1, interlace=True, idat_size=5)
        elif case == "mixed 0-4":
            kinds = RNG.integers(0, 5, shape[0])
            kinds[RNG.integers(0, shape[0])] = RNG.integers(3, 5)  # at least one Average or Paeth row
            data = png(image, filters=kinds.tolist(), idat_size=9)
        else:
            data = png(image, filters={"average": 3, "paeth": 4}[case], idat_size=9)
        want = _opencv(data)
        _same(want, image)  # the hand-written file is right
        _same(_read(data), want)
        assert pngdecode.decode_gray(data) is None


def test_one_paeth_row_sends_the_file_to_opencv():
    image = _image((9, 13), np.uint16)
    data = png(image, filters=[1, 2, 1, 0, 4, 1, 2, 2, 1])
    assert pngdecode.decode_gray(data) is None
    _same(_read(data), image)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_library_writers(tmp_path, dtype):
    image = _image((37, 53), dtype, smooth=True)
    image[5:9] = RNG.integers(0, 200, (4, 53))
    cv2.imwrite(str(tmp_path / "cv.png"), image)
    Image.fromarray(image).save(tmp_path / "pil.png")
    for name in ("cv.png", "pil.png"):
        data = (tmp_path / name).read_bytes()
        _same(_read(data), _opencv(data))
    # OpenCV writes Sub rows only: its files (every map this project writes) take the fast path
    assert pngdecode.decode_gray((tmp_path / "cv.png").read_bytes()) is not None


def test_prefix_scan_equals_cumsum():
    for count in [1, 2, 3, 4, 5, 8, 15, 16, 17, 35, 99, 1242]:
        block = RNG.integers(0, 256, (count, 5)).astype(np.uint8)
        want = np.cumsum(block, axis=0, dtype=np.uint8)
        pngdecode._prefix_rows(block)
        np.testing.assert_array_equal(block, want)


def test_zlib_fallback_gives_the_same_arrays(monkeypatch):
    image = _image((21, 31), np.uint16)
    data = png(image, filters=[1, 2, 0] * 7, idat_size=50)
    monkeypatch.setattr(pngdecode, "_inflate_module", zlib)
    _same(pngdecode.decode_gray(data), image)
    assert pngdecode.decode_gray(png(image, stream=zlib.compress(raw_stream(image, 1))[:-1])) is None


def _ihdr(image: np.ndarray) -> bytes:
    return struct.pack(">IIBBBBB", image.shape[1], image.shape[0], 16, 0, 0, 0, 0)


def _damaged(image: np.ndarray) -> dict[str, bytes]:
    """Files libpng (so OpenCV) refuses: each must fall back and fail as before."""
    good = png(image, filters=1)
    stream = zlib.compress(raw_stream(image, 1))
    head = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", _ihdr(image))
    split = png(image, filters=1, idat_size=20)
    first_idat_end = split.index(b"IDAT") + 4 + 20 + 4
    return {
        "idat crc": head + chunk(b"IDAT", stream, crc=1) + chunk(b"IEND", b""),
        "ihdr crc": b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", _ihdr(image), crc=5) + chunk(b"IDAT", stream)
                    + chunk(b"IEND", b""),
        "truncated": good[: len(good) // 2],
        "no IEND": good[:-12],
        "adler32": png(image, stream=stream[:-1] + bytes([stream[-1] ^ 1])),
        "filter type 5": png(image, stream=zlib.compress(b"\x05" + raw_stream(image, 1)[1:])),
        "too little data": png(image, stream=zlib.compress(raw_stream(image, 1)[:-5])),
        "unfinished stream": png(image, stream=stream[:-4]),
        "IDAT after tEXt": split[:first_idat_end] + chunk(b"tEXt", b"a\0b") + split[first_idat_end:],
        "unknown critical chunk": png(image, before=[chunk(b"ABCD", b"x")]),
        "bit flip": png(image, stream=stream[:10] + bytes([stream[10] ^ 0x40]) + stream[11:]),
    }


def test_damaged_files_fail_as_before(tmp_path):
    image = _image((12, 20), np.uint16, smooth=True)
    for name, data in _damaged(image).items():
        assert pngdecode.decode_gray(data) is None, name
        path = tmp_path / "bad.png"
        path.write_bytes(data)
        if _opencv(data) is not None:  # a flipped bit can still inflate; then libpng's array it is
            _same(io.read_png16(path), _opencv(data))
            continue
        with pytest.raises(io.DisparityFormatError, match="bad.png: .*could not be decoded"):
            io.read_png16(path)


def test_harmless_oddities_decode_like_opencv():
    """Files libpng reads with at most a warning: the same array on both paths."""
    image = _image((12, 20), np.uint16, smooth=True)
    stream = zlib.compress(raw_stream(image, 1))
    text = [chunk(b"tEXt", b"Title\0x"), chunk(b"zTXt", b"k\0\0" + zlib.compress(b"v")), chunk(b"iTXt", b"k\0\0\0\0\0v"),
            chunk(b"tIME", struct.pack(">HBBBBB", 2026, 12, 21, 10, 0, 0)), chunk(b"pHYs", struct.pack(">IIB", 1, 1, 1))]
    cases = {
        "iend crc": png(image)[:-4] + b"\0\0\0\0",
        "trailing bytes": png(image) + b"garbage",
        "chunk after IEND": png(image) + chunk(b"ABCD", b"x"),
        "extra zlib data": png(image, stream=stream + b"\0\0\0"),
        "too much data": png(image, stream=zlib.compress(raw_stream(image, 1) + b"\0" * 23)),
        "text before": png(image, before=text),
        "text after": png(image, after=text),
        "bad ancillary crc": png(image, before=[chunk(b"tEXt", b"a\0b", crc=3)]),
        "tRNS": png(image, before=[chunk(b"tRNS", b"\0\0")]),
        "empty IDAT": png(image, before=[chunk(b"IDAT", b"")]),
    }
    fast = {"iend crc", "trailing bytes", "chunk after IEND", "text before", "text after", "bad ancillary crc",
            "empty IDAT"}
    for name, data in cases.items():
        want = _opencv(data)
        _same(want, image)
        _same(_read(data), want)
        assert (pngdecode.decode_gray(data) is not None) == (name in fast), name


def test_flavours_the_readers_refuse_stay_refused(tmp_path):
    grey_alpha = np.stack([_image((6, 8), np.uint16), _image((6, 8), np.uint16)], axis=2)
    (tmp_path / "ga.png").write_bytes(png(grey_alpha, colour_type=4, filters=1))
    with pytest.raises(io.DisparityFormatError, match="16-bit grayscale\\+alpha PNG"):
        io.read_kitti_disparity(tmp_path / "ga.png")
    ids = _image((6, 8), np.uint8) % 4
    (tmp_path / "pal.png").write_bytes(png(ids, colour_type=3, filters=1, palette=bytes(range(12))))
    with pytest.raises(io.MaskFormatError, match="8-bit palette PNG"):
        io.read_obj_map(tmp_path / "pal.png")
    assert pngdecode.decode_gray((tmp_path / "ga.png").read_bytes()) is None


def test_readers_results_are_their_own(tmp_path):
    """A later read never changes an earlier result (no decoder buffer is shared between calls)."""
    first, second = _image((10, 14), np.uint16), _image((10, 14), np.uint16)
    io.write_png16(tmp_path / "a.png", first)
    io.write_png16(tmp_path / "b.png", second)
    disparity, valid = io.read_kitti_disparity(tmp_path / "a.png")
    kept = disparity.copy()
    io.read_kitti_disparity(tmp_path / "b.png")
    io.read_kitti_valid(tmp_path / "b.png")
    np.testing.assert_array_equal(disparity, kept)
    np.testing.assert_array_equal(disparity, first.astype(np.float32) / 256)
    np.testing.assert_array_equal(valid, first > 0)
    values = io.read_png16(tmp_path / "a.png")  # the public uint16 reader returns a new array
    io.read_png16(tmp_path / "b.png")
    _same(values, first)


def test_kitti_prediction_values(tmp_path):
    values = _image((9, 12), np.uint16)
    values[0, :3] = 0
    io.write_png16(tmp_path / "p.png", values)
    prediction = io.decode_kitti_prediction(io.read_png16(tmp_path / "p.png"))
    disparity, valid = io.decode_kitti_disparity(values)
    disparity[~valid] = np.inf  # what the folder method did before
    _same(prediction, disparity)


def _kitti_sample(sample_id: str):
    from ggev_eval.datasets.base import Sample

    def fail():
        raise AssertionError("folder must not decode images")

    return Sample(id=sample_id, dataset="kitti2015", split="training", paths={}, meta={}, _load_left=fail,
                  _load_right=fail)


def _folder_case(tmp_path, sample_id: str):
    """A folder holding one KITTI prediction: (method, sample, stored values, the file's content identity)."""
    from ggev_eval.io.identity import file_identity

    values = _image((9, 12), np.uint16)
    io.write_png16(tmp_path / f"{sample_id}.png", values)
    return (FolderMethod(tmp_path), _kitti_sample(sample_id), values,
            file_identity(tmp_path / f"{sample_id}.png", content=True))


def _no_read(path, *args, **kwargs):
    raise AssertionError(f"{path} read a second time")


def test_folder_reads_each_prediction_once(tmp_path, monkeypatch):
    from ggev_eval.io import identity

    method, sample, values, expected = _folder_case(tmp_path, "000003_10")
    stat_key = method.method_inputs(sample)
    assert stat_key == {"prediction": {k: v for k, v in expected.items() if k != "sha256"}}
    monkeypatch.setattr(identity, "sha256_file", _no_read)
    prediction = method.predict(sample)
    _same(prediction, io.decode_kitti_prediction(values))
    assert method.method_inputs(sample, content=True) == {"prediction": expected}
    monkeypatch.undo()
    # without a predict right before, content=True reads and hashes the file itself
    assert method.method_inputs(sample, content=True) == {"prediction": expected}
    other = _kitti_sample("000003_10")  # an equal but distinct sample object shares nothing
    assert method._recall(method._reads, other) is None
    copy = pickle.loads(pickle.dumps(method))
    _same(copy.predict(sample), prediction)


def test_folder_keyed_on_content_before_a_predict_hashes_the_file_itself(tmp_path, monkeypatch):
    """Not the runner's order (it predicts before keying on content), but still right: the content key hashes
    the file, and the predict that follows reads it and serves the next content key from that read."""
    from ggev_eval.io import identity

    method, sample, values, expected = _folder_case(tmp_path, "000004_10")
    assert method.method_inputs(sample, content=True) == {"prediction": expected}
    _same(method.predict(sample), io.decode_kitti_prediction(values))
    monkeypatch.setattr(identity, "read_identified", _no_read)
    monkeypatch.setattr(identity, "sha256_file", _no_read)
    assert method.method_inputs(sample, content=True) == {"prediction": expected}
    with pytest.raises(AssertionError, match="read a second time"):
        method.method_inputs(sample, content=True)  # the kept identity served one content key
