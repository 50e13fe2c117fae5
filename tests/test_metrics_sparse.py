"""The sparse scoring path (issue 14): statistics computed on the ground truth's valid pixels equal a dense
reference that fills and masks whole frames; the sparse form round-trips, pickles and orders pixels as the
KITTI devkit loops over them."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from ggev_eval.datasets.base import GroundTruth
from ggev_eval.datasets.sparse import SparseGroundTruth
from ggev_eval.metrics import KITTI_DEVKIT, ScoringRules, image_statistics, interpolate_background, prediction_valid
from ggev_eval.metrics.fill import HoleRuns, row_neighbours
from ggev_eval.metrics.rules import quantize_kitti_png

f32 = np.float32


def dense_reference(pred, gt: GroundTruth, mask, rules, thresholds=("1", "3")):
    """Whole-frame reference: transform, fill, mask; sums over the region's pixels in the devkit's order."""
    p = np.asarray(pred, np.float32)
    if rules.quantize:
        p = quantize_kitti_png(p)[0]
    with np.errstate(invalid="ignore"):
        est = prediction_valid(p, rules.invalid_values, width=p.shape[1])
    if rules.invalid == "interpolate":
        p = interpolate_background(p, est)
    region = mask & np.asarray(gt.valid, bool)
    if rules.gt_max is not None:
        with np.errstate(invalid="ignore"):
            region &= np.abs(gt.disparity) < f32(rules.gt_max)
    scored = region if rules.invalid == "interpolate" else region & est
    with np.errstate(invalid="ignore", over="ignore"):
        err = np.abs(p - gt.disparity)
    order = (lambda a: a.T) if rules.arithmetic == "kitti-float32" else (lambda a: a)
    e = order(err)[order(scored)]
    g = order(gt.disparity)[order(scored)]
    with np.errstate(invalid="ignore", divide="ignore"):
        d1 = int(np.count_nonzero((e > 3) & (e.astype(np.float64) / np.abs(g).astype(np.float64) > 0.05)))
    return {"pixels": int(region.sum()), "estimated": int((region & est).sum()), "scored": int(scored.sum()),
            "d1": d1, "sum_abs": float(np.sum(e, dtype=np.float64)),
            "sum_f32": float(np.cumsum(e, dtype=np.float32)[-1]) if e.size else 0.0,
            "bad": {t: int(np.count_nonzero(e > f32(float(t)))) for t in thresholds}}


def scene(seed: int, shape=(23, 41)):
    rng = np.random.default_rng(seed)
    base = rng.uniform(1, 120, shape).astype(np.float32)
    valid = rng.random(shape) > 0.4
    valid[:3] = False  # LiDAR style: nothing at the top
    noc = valid & (rng.random(shape) > 0.2)
    fg = valid & (rng.random(shape) > 0.7)
    gt = GroundTruth(np.where(valid, base, f32(0)), valid, {"noc": noc, "fg": fg, "bg": valid & ~fg})
    return rng, base, gt


def predictions(rng, base):
    """Short and long hole runs, whole empty rows (top, middle, bottom), NaN/inf/-inf/-0.0, all invalid."""
    shape = base.shape
    noisy = (base + rng.normal(0, 3, shape)).astype(np.float32)
    short = noisy.copy()
    short[rng.random(shape) < 0.05] = -1
    short[rng.random(shape) < 0.02] = np.nan
    short[rng.random(shape) < 0.02] = np.inf
    short[rng.random(shape) < 0.02] = -0.0
    long = short.copy()
    long[:, :25] = -np.inf  # runs longer than the walk
    rows = short.copy()
    rows[[0, 1, 9, 10, -1]] = -5  # empty rows: copied from the nearest valid row, or left unfilled
    return {"noisy": noisy, "short": short, "long": long, "rows": rows,
            "all-invalid": np.full(shape, -1, np.float32), "one-valid": np.where(np.arange(shape[1]) == 7, 5.0,
                                                                                 -1).astype(np.float32)
            * np.ones((shape[0], 1), np.float32)}


RULES = [KITTI_DEVKIT, ScoringRules(invalid="interpolate", invalid_values="kitti", quantize="kitti-png",
                                    arithmetic="kitti-float32"),
         ScoringRules(invalid="interpolate", invalid_values="eth3d", gt_max=100.0),
         ScoringRules(invalid="bad", invalid_values="kitti", arithmetic="kitti-float32"),
         ScoringRules(invalid="exclude", invalid_values="eth3d", gt_max=90.0)]


@pytest.mark.parametrize("rules", RULES, ids=lambda r: f"{r.invalid}-{r.invalid_values}-{r.arithmetic}-{r.gt_max}")
@pytest.mark.parametrize("seed", [0, 1])
def test_sparse_statistics_equal_the_whole_frame_reference(rules, seed):
    rng, base, gt = scene(seed)
    regions = {"all": np.ones(base.shape, bool), "noc": gt.regions["noc"], "occ": ~gt.regions["noc"],
               "all&fg": gt.regions["fg"], "noc&bg": gt.regions["noc"] & gt.regions["bg"]}
    keys = [f"{r}/{m}" for r in regions for m in ("d1", "epe", "bad-1", "bad-3")]
    for name, pred in predictions(rng, base).items():
        stats = image_statistics(pred, gt, keys, rules)
        for region, mask in regions.items():
            ref = dense_reference(pred, gt, mask, rules)
            got = stats.regions[region]
            assert (got.pixels, got.estimated, got.scored, got.d1) == \
                   (ref["pixels"], ref["estimated"], ref["scored"], ref["d1"]), (name, region)
            assert dict(got.bad) == ref["bad"], (name, region)
            assert got.sum_abs == ref["sum_abs"], (name, region)  # bit for bit: same values, same order
            if rules.arithmetic == "kitti-float32":
                assert got.sum_abs_f32 == ref["sum_f32"], (name, region)


def test_ground_truth_with_nan_and_inf_inside_valid_and_many_masks():
    """A GroundTruth built in code may mark NaN/inf pixels valid and carry more than 8 masks."""
    rng, base, gt = scene(4)
    disparity = gt.disparity.copy()
    disparity[5, :10] = np.nan
    disparity[6, :10] = np.inf
    valid = gt.valid.copy()
    valid[5:7, :10] = True
    masks = {f"m{i}": valid & (rng.random(base.shape) > 0.5) for i in range(10)}
    many = GroundTruth(disparity, valid, {"noc": gt.regions["noc"] & valid, **masks})
    pred = predictions(rng, base)["short"]
    rules = ScoringRules(invalid="exclude", invalid_values="kitti")
    keys = ["all/epe", "all/d1", "all/bad-1", "noc&m3/epe", "all&m9/bad-3", "noc&m0/d1"]
    stats = image_statistics(pred, many, keys, rules)
    for region, mask in (("all", np.ones(base.shape, bool)), ("noc&m3", many.regions["noc"] & masks["m3"]),
                         ("all&m9", masks["m9"]), ("noc&m0", many.regions["noc"] & masks["m0"])):
        ref = dense_reference(pred, many, mask, rules)
        got = stats.regions[region]
        assert (got.pixels, got.scored) == (ref["pixels"], ref["scored"]), region
        assert got.d1 in (None, ref["d1"]) and (got.d1 is not None) == (region in ("all", "noc&m0")), region
        if f"{region}/epe" in keys:  # NaN and inf ground truth make NaN and inf sums, as in a dense sum
            assert np.array_equal(got.sum_abs, ref["sum_abs"], equal_nan=True), region
        if f"{region}/bad-3" in keys:
            assert got.bad["3"] == ref["bad"]["3"], region


def test_empty_regions_and_no_valid_pixel():
    shape = (4, 6)
    gt = GroundTruth(np.zeros(shape, np.float32), np.zeros(shape, bool), {"noc": np.zeros(shape, bool)})
    stats = image_statistics(np.ones(shape, np.float32), gt, ["all/epe", "noc/d1", "all/a50"], KITTI_DEVKIT)
    assert all(r.pixels == 0 and r.scored == 0 for r in stats.regions.values())
    assert stats.regions["noc"].d1 == 0 and stats.regions["all"].sum_abs == 0.0


def test_sparse_form_round_trip_order_and_pickle():
    _, base, gt = scene(2)
    sparse = gt.sparse
    assert sparse is gt.sparse  # built once
    assert np.array_equal(sparse.index, np.flatnonzero(gt.valid))
    assert sparse.names == ("noc", "fg", "bg") and sparse.region_counts()["fg"] == int(gt.regions["fg"].sum())
    # column-major order: the devkit's for u { for v }
    expected = np.flatnonzero(gt.valid.T)  # (u, v) flat indices
    u, v = np.divmod(expected, base.shape[0])
    assert np.array_equal(sparse.index[sparse.column_order], v * base.shape[1] + u)
    back = GroundTruth.from_sparse(sparse)
    assert back.dense_arrays() is None and back.shape == base.shape
    assert back.disparity.tobytes() == gt.disparity.tobytes() and np.array_equal(back.valid, gt.valid)
    assert all(np.array_equal(back.regions[k], gt.regions[k]) for k in gt.regions)
    for item in (gt, GroundTruth.from_sparse(sparse)):
        again = pickle.loads(pickle.dumps(item))
        assert np.array_equal(again.sparse.index, sparse.index) and again.shape == base.shape
    with pytest.raises(AttributeError):
        gt.disparity = base  # read-only, as the frozen dataclass was
    with pytest.raises(ValueError, match="region mask 'noc' has shape"):
        GroundTruth(base, gt.valid, {"noc": np.ones((2, 2), bool)}).sparse


@pytest.mark.parametrize("seed", range(6))
def test_row_walk_finds_the_sources_hole_runs_find(seed):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 12)), int(rng.integers(1, 40)))
    valid = rng.random(shape) < rng.choice([0.3, 0.8, 0.97])
    holes = np.flatnonzero(~valid)
    if not holes.size:
        return
    walked = row_neighbours(lambda at: valid.reshape(-1)[at], shape[1], holes, steps=4)
    expected = HoleRuns(shape, holes).sources(holes)
    if walked is not None:
        assert all(np.array_equal(a, b) for a, b in zip(walked, expected))
    else:  # a run longer than the walk, or an empty row
        runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[1], valid.reshape(-1).view(np.int8), [1]]))))
        assert (~valid).all(axis=1).any() or runs.max() > 4
