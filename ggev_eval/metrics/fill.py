"""KITTI devkit hole filling (``DisparityImage::interpolateBackground`` in ``io_disp.h``), vectorised.

The devkit fills a sparse prediction before scoring it:

1. Per row, a run of invalid pixels with a valid pixel on both sides takes the MIN of those two neighbours
   ("background" = the farther surface).
2. Per row, pixels before the first valid pixel take its value, pixels after the last valid one take that.
3. Per column, rows above the first valid row take its value and rows below the last valid row take
   that. After step 2 a row is either complete or entirely invalid, so this only fills all-invalid rows at
   the top and bottom; an all-invalid row between valid rows is left as it is, and so is an image with
   no valid pixel at all.

Pixels the devkit leaves unfilled keep its in-memory "invalid" value -1 and are scored as a prediction of
-1 px, exactly as the devkit does.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

UNFILLED = np.float32(-1.0)
"""The value the devkit gives a pixel it cannot fill (its invalid marker)."""


def interpolate_background(disparity: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill the invalid pixels of a disparity map the way the KITTI stereo devkit does.

    Args:
        disparity: (H, W) disparities; only the ``valid`` pixels are read.
        valid: (H, W) bool, the pixels holding an estimate.

    Returns:
        A new (H, W) float32 array: valid pixels unchanged, holes filled, unfillable pixels -1.

    >>> d = np.array([[0, 5, 0, 0, 3, 0]], np.float32)
    >>> interpolate_background(d, d > 0).tolist()
    [[5.0, 5.0, 3.0, 3.0, 3.0, 3.0]]
    """
    disparity = np.asarray(disparity)
    valid = np.asarray(valid, dtype=bool)
    if disparity.ndim != 2 or valid.shape != disparity.shape:
        raise ValueError(f"interpolate_background needs (H, W) disparity and valid of one shape, got "
                         f"{disparity.shape} and {valid.shape}")
    out = np.where(valid, disparity, UNFILLED).astype(np.float32, copy=False)
    holes = np.flatnonzero(~valid)  # row-major flat indices of the invalid pixels, sorted
    if holes.size:
        flat = out.reshape(-1)
        first, second, kind = HoleRuns(valid.shape, holes).sources(holes)
        flat[holes] = fill_values(flat[first], flat[second], kind)
    return out


def row_neighbours(is_valid: Callable[[np.ndarray], np.ndarray], width: int, holes: np.ndarray,
                   steps: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The nearest valid pixel left and right of each hole within its row, by walking at most ``steps``
    pixels: :meth:`HoleRuns.sources` for holes in short runs without a pass over the frame.

    ``is_valid(positions)`` says which flat indices hold a valid value. Returns ``(first, second, kind)``,
    or ``None`` when a walk is longer than ``steps`` or a hole's whole row is invalid (then use
    :class:`HoleRuns`, which also knows the column pass).
    """
    column = holes % width
    n = holes.size
    # both walks at once: the first n walk left, the next n right
    start = np.concatenate([holes, holes])
    direction = np.repeat(np.array([-1, 1], dtype=holes.dtype), n)
    room = np.concatenate([column, width - 1 - column])
    found = np.full(2 * n, -1, dtype=holes.dtype)
    todo = np.arange(2 * n)
    for k in range(1, steps + 1):
        todo = todo[room[todo] >= k]  # the others reached their row's end
        if not todo.size:
            break
        at = start[todo] + direction[todo] * k
        ok = is_valid(at)
        found[todo[ok]] = at[ok]
        todo = todo[~ok]
    else:
        if todo[room[todo] > steps].size:
            return None
    left, right = found[:n], found[n:]
    has_left, has_right = left >= 0, right >= 0
    if not (has_left | has_right).all():
        return None  # a whole invalid row: the column pass decides
    first = np.where(has_left, left, right)
    return first, np.where(has_left & has_right, right, first), has_left.astype(np.int8) + has_right


def fill_values(first: np.ndarray, second: np.ndarray, kind: np.ndarray) -> np.ndarray:
    """The filled values from the values at :meth:`HoleRuns.sources`: ``min(first, second)`` (an interior
    run), ``first`` (a run at a row end, or a row copied from the first/last valid row) or -1 (unfillable)."""
    return np.where(kind == 2, np.minimum(first, second), np.where(kind == 1, first, UNFILLED))


class HoleRuns:
    """The runs of invalid pixels of one (H, W) validity mask, each within one row, and where the devkit
    takes each hole's value from: what :func:`interpolate_background` computes, for any set of holes.

    The metric engine asks only for the holes that carry ground truth (a scored prediction needs no
    full-frame fill); :func:`interpolate_background` asks for all of them. Work is O(number of holes).
    """

    def __init__(self, shape: tuple[int, int], holes: np.ndarray):
        """``holes``: the flat indices of every invalid pixel of an ``shape`` frame, ascending."""
        self.height, self.width = shape
        self.holes = holes
        width = self.width
        # Split the holes into runs of consecutive pixels within one row.
        hole_rows = holes // width
        new_run = np.empty(holes.size, dtype=bool)
        new_run[:1] = True
        np.not_equal(np.diff(holes), 1, out=new_run[1:])
        new_run[1:] |= hole_rows[1:] != hole_rows[:-1]
        run_first = np.flatnonzero(new_run)
        run_last = np.append(run_first[1:] - 1, holes.size - 1)
        start, stop = holes[run_first], holes[run_last]  # first and last pixel of each run
        has_left = start % width > 0
        has_right = stop % width < width - 1
        self.start = start
        # Interior run: min of its two neighbours; leading run: first valid value; trailing: last valid.
        # A run with neither neighbour is a whole empty row, filled by the column pass.
        self.first = np.where(has_left, start - 1, stop + 1)
        self.second = np.where(has_left & has_right, stop + 1, self.first)
        self.kind = has_left.astype(np.int8) + has_right
        empty_row = np.zeros(self.height, dtype=bool)
        empty_row[hole_rows[run_first[self.kind == 0]]] = True
        valid_rows = np.flatnonzero(~empty_row)
        # After the row pass a row is complete or entirely invalid: rows above the first valid row copy it,
        # rows below the last copy that one; empty rows between them, or every row, stay unfilled.
        self.rows = (int(valid_rows[0]), int(valid_rows[-1])) if valid_rows.size else None

    def sources(self, holes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For holes (flat indices of invalid pixels): ``(first, second, kind)`` for :func:`fill_values`;
        ``first`` and ``second`` are valid pixels (or any index where ``kind`` is 0)."""
        run = np.searchsorted(self.start, holes, side="right") - 1
        first, second, kind = self.first[run], self.second[run], self.kind[run]
        copied = np.flatnonzero(kind == 0)
        if copied.size and self.rows is not None:
            row, column = np.divmod(holes[copied], self.width)
            top, bottom = self.rows
            source_row = np.where(row < top, top, np.where(row > bottom, bottom, -1))
            inside = source_row >= 0
            copied, target = copied[inside], source_row[inside] * self.width + column[inside]
            # the target is a valid pixel, or a hole of a row that has a valid pixel (never a copied one)
            target_run = np.searchsorted(self.start, target, side="right") - 1
            at = np.minimum(np.searchsorted(self.holes, target), self.holes.size - 1)
            is_valid = self.holes[at] != target
            first[copied] = np.where(is_valid, target, self.first[target_run])
            second[copied] = np.where(is_valid, target, self.second[target_run])
            kind[copied] = np.where(is_valid, 1, self.kind[target_run])
        first[kind == 0] = 0
        second[kind == 0] = 0
        return first, second, kind
