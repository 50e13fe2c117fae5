"""The runner: protocol entries x a method -> cached predictions -> per-image statistics -> results.

For each benchmark entry the runner lists the split's samples (deterministic order), then streams them
through three overlapping stages, in the manner of detectron2's ``inference_on_dataset``:

* **data**: a small thread pool decodes the next images ahead of time (bounded prefetch), so the device
  never waits on PNG decoding;
* **compute**: the calling thread runs the method (the only thread that touches the model/device);
* **eval**: another pool loads the ground truth, computes the per-image sufficient statistics, and writes
  the prediction and the statistics into the run's :class:`~ggev_eval.store.PredictionStore`.

A method without images (``folder``: its predictions are files) has nothing for the calling thread to
feed, so each worker of one pool (sized to the usable cores) keys, reads, scores and caches whole samples:
every core stays busy from the first sample to the last, with no hand-off between stages and no serial tail.
The workers are forked processes (:mod:`ggev_eval.workers`: scoring is many short numpy calls and some Python,
which threads would run in turns on the GIL) where the platform forks and no torch is in the process, threads
otherwise (``RunOptions.pool``); each sends back its statistics and counters, and the results are identical. With
the ground-truth cache (:mod:`ggev_eval.gtcache`) a KITTI sample's ground truth is decoded once per machine.

Times are reported separately (data = time the compute thread waited for inputs, compute = time inside
the method, eval = scoring time summed over workers, wall). A sample whose statistics are cached is not
recomputed, so an interrupted run resumes where it stopped and, because statistics round-trip exactly
through JSON, gives the same result as an uninterrupted one. Iteration sweeps fit the same loop: an
:class:`~ggev_eval.methods.base.IterativeMethod` returns every requested iteration count from one forward
and each count is cached and scored on its own.

Per-sample model time (``model_s``): from the decoded host images to the host disparity the method
returns (returning a host array synchronises a GPU), the first sample of each entry after an untimed
warm-up when the method has ``warmup``. It is cached with each prediction and its statistics.

The format-only path (:func:`predict_only`, mmsegmentation's ``format_only``) runs a method over any
split, test splits included, without loading ground truth: predictions and model times are cached and
handed to a consumer (a submission writer) instead of being scored.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
import threading
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from ggev_eval import datasets, distributed, metrics
from ggev_eval.datasets.base import PREDICTION_INPUTS, Sample
from ggev_eval.errors import InputError
from ggev_eval.gtcache import GroundTruthCache
from ggev_eval.methods.base import EntrySettings, IterativeMethod, Method
from ggev_eval.metrics.stats import ImageStats
from ggev_eval.protocol import BenchmarkConfig, ProtocolConfig
from ggev_eval.provenance import run_provenance, utc_now
from ggev_eval.results import BenchmarkResult, RunResult, write_results
from ggev_eval.store import DAMAGED, PredictionStore, check_out_dir
from ggev_eval.workers import ForkedWorkers, fork_available

if TYPE_CHECKING:
    from concurrent.futures import Future

__all__ = [
    "RunOptions",
    "EntryPlan",
    "EntryOutcome",
    "PredictionRecord",
    "predict_only",
    "FormatOnlyResult",
    "FormatOnlyEntry",
    "Progress",
    "make_progress",
    "plan_entries",
    "run_entry",
    "evaluate",
    "evaluate_sweep",
    "score_sample",
    "aggregate_entry",
    "recompute_lines",
]

# Type of the scoring function: (entry, sample, prediction) -> per-image statistics (ImageStats).
ScoreFn = Callable[[BenchmarkConfig, Sample, np.ndarray], "ImageStats"]


@dataclass(frozen=True)
class PredictionRecord:
    """One prediction as the format-only path hands it to its consumer."""

    entry: BenchmarkConfig
    sample: Sample
    iterations: int | None
    disparity: np.ndarray
    #: Seconds from host images to host disparity (``None``: a cached prediction from before times were kept).
    model_s: float | None
    #: Whether it came from the cache rather than from running the method now.
    cached: bool


# Type of the format-only consumer; called from worker threads, one call at a time.
ConsumerFn = Callable[[PredictionRecord], None]


# ------------------------------------------------------------------------------------------- scoring


def score_sample(entry: BenchmarkConfig, sample: Sample, prediction: np.ndarray) -> ImageStats:
    """Per-image sufficient statistics of one prediction under the entry's rules.

    The aggregation uses the returned object as it is; the cache stores its ``to_dict()`` form, which
    round-trips exactly (so a resumed run aggregates the same numbers).

    Layout facts come from the sample's ``meta``, whichever reader made it: ``ndisp``/``isint`` (calib.txt,
    for clip and rounding; the protocol allows those rules only where the dataset descriptor says
    ``calib_rules``) and ``gt_scale`` (the ground truth's resolution over the images', MiddEval3; the
    prediction is upsampled by it when the entry says ``upsample = "replicate"``).
    """
    ground_truth = sample.load_gt()
    meta = sample.meta
    scale = int(meta.get("gt_scale", 1) or 1)
    if scale != 1 and entry.upsample != "replicate":
        raise InputError(f"{entry.name}: {sample.id!r} has ground truth {scale}x finer than its images but the "
                         f"protocol entry does not say upsample = 'replicate'")
    expected = tuple(n // scale for n in ground_truth.shape)
    if prediction.shape != expected:
        raise ValueError(
            f"{entry.name}: the prediction for {sample.id!r} is {prediction.shape[1]}x{prediction.shape[0]}, "
            f"expected {expected[1]}x{expected[0]} (the images' size)")
    needs_calib = entry.clip or entry.round_to_int
    return metrics.image_statistics(
        prediction, ground_truth, entry.metrics, entry.scoring_rules(),
        ndisp=meta.get("ndisp") if needs_calib else None,
        isint=bool(meta.get("isint", False)) if needs_calib else False, scale=scale,
    )


def aggregate_entry(entry: BenchmarkConfig, sample_ids: Sequence[str], stats: Sequence[ImageStats]):
    """Aggregate per-image statistics into ``(metrics, per_image, region_share, skipped, notes)``."""
    plan = entry.aggregation_plan
    weights = None
    if entry.weights is not None:
        missing = [sid for sid in sample_ids if sid not in entry.weights]
        if missing and plan.needs_weights:
            raise InputError(f"{entry.name}: no weight for sample(s) {', '.join(missing)} in the protocol's weights")
        weights = [entry.weights.get(sid, 0.0) for sid in sample_ids]
    result = plan.aggregate(stats, weights=weights)
    per_image = [(sid, metrics.image_values(s, entry.metrics)) for sid, s in zip(sample_ids, stats)]
    skipped_by_sample: dict[int, list[str]] = {}
    for key, indices in result.empty.items():
        for index in indices:
            skipped_by_sample.setdefault(index, []).append(key)
    skipped = [
        {"sample": sample_ids[i], "keys": sorted(keys), "reason": "no valid ground-truth pixel in the key's region"}
        for i, keys in sorted(skipped_by_sample.items())
    ]
    return dict(result.values), per_image, dict(result.region_share), skipped, list(result.notes)


# ------------------------------------------------------------------------------------------ progress


class Progress:
    """Progress reporting: a rich bar with ETA on a terminal, plain lines (about every 10%) otherwise."""

    def __init__(self, *, enabled: bool = True, stream=None, rich: bool | None = None) -> None:
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.rich = (getattr(self.stream, "isatty", lambda: False)() if rich is None else rich) and enabled
        self._lock = threading.Lock()
        self._progress = None

    def start(self, label: str, total: int, done: int) -> "ProgressTask":
        return ProgressTask(self, label, total, done)


class ProgressTask:
    """One entry's progress; :meth:`advance` may be called from worker threads."""

    def __init__(self, owner: Progress, label: str, total: int, done: int) -> None:
        self.owner, self.label, self.total, self.done = owner, label, total, done
        self.started = time.perf_counter()
        self.first_done = done
        self._next_line = 0
        self._bar = None
        if not owner.enabled:
            return
        if owner.rich:
            from rich.console import Console  # only on a terminal: plain-line runs (CI) never import rich
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self._bar = RichProgress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                     TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                     console=Console(file=owner.stream), transient=False)
            self._bar.start()
            self._task = self._bar.add_task(label, total=total, completed=done)
        else:
            cached = f" ({done} cached)" if done else ""
            self._print(f"{label}: {total} samples{cached}")
            self._next_line = done + max(1, math.ceil(total / 10))

    def _print(self, text: str) -> None:
        print(text, file=self.owner.stream, flush=True)

    def advance(self) -> None:
        with self.owner._lock:
            self.done += 1
            if not self.owner.enabled:
                return
            if self._bar is not None:
                self._bar.update(self._task, completed=self.done)
            elif self.done >= self._next_line or self.done == self.total:
                elapsed = time.perf_counter() - self.started
                computed = self.done - self.first_done
                rate = elapsed / computed if computed else float("nan")
                remaining = rate * (self.total - self.done)
                eta = f", ETA {remaining:.0f} s" if self.done < self.total and math.isfinite(remaining) else ""
                self._print(f"{self.label}: {self.done}/{self.total} ({100 * self.done / self.total:.0f}%), "
                            f"{rate:.2f} s/sample{eta}")
                self._next_line = self.done + max(1, math.ceil(self.total / 10))

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None


def make_progress(enabled: bool = True, stream=None) -> Progress:
    """The default progress reporter for the CLI (rich on a terminal, plain lines otherwise)."""
    return Progress(enabled=enabled, stream=stream)


@dataclass(frozen=True)
class RunOptions:
    """How to run (not what: the protocol and method say that); one object through every runner layer.

    Attributes:
        data_root, root_overrides: Where the datasets are (``--data-root``, ``--root NAME=DIR``).
        only: Run only these protocol entries.
        limit: Only the first N samples of each split (deterministic order).
        iterations: Override the protocol's iteration count (recorded in the results).
        fresh: Discard the run directory's cache first.
        progress: Progress reporter (``None``: silent).
        score: Per-image scoring function (tests substitute their own; for an image-free method it runs in
            the worker processes, so side effects stay there).
        loaders, scorers: Worker threads decoding inputs / scoring and caching (default: the cores this
            process may use). An image-free method (``folder``) runs whole samples in the ``scorers`` pool.
        argv: The command line recorded in provenance (default ``sys.argv``).
        model_time: Add the per-sample ``model_s`` column to ``per_image.csv`` (the CLI does). Off by
            default so a library run's ``per_image.csv`` is byte-identical across runs and resumes.
        gt_cache: Keep decoded ground truth under ``$GGEV_CACHE`` (:mod:`ggev_eval.gtcache`) for the
            readers that declare it (KITTI); ``False`` decodes every file every time (``--no-gt-cache``).
        pool: Where an image-free method's whole samples run (:data:`POOLS`): ``"auto"`` forks ``scorers``
            worker processes where that is safe (no torch in the process, a platform that forks), else
            threads; ``"processes"`` / ``"threads"`` choose (the results are identical either way).
    """

    data_root: Any = None
    root_overrides: Mapping[str, Any] | None = None
    only: Sequence[str] | None = None
    limit: int | None = None
    iterations: int | None = None
    fresh: bool = False
    progress: Progress | None = None
    score: ScoreFn = score_sample
    loaders: int = field(default_factory=lambda: usable_cores())
    scorers: int = field(default_factory=lambda: usable_cores())
    argv: list[str] | None = None
    model_time: bool = False
    gt_cache: bool = True
    pool: str = "auto"


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _options(run: RunOptions | None, fields: Mapping[str, Any]) -> RunOptions:
    """``run`` with ``fields`` applied (evaluate's keyword shorthand), or a new :class:`RunOptions`."""
    try:
        return dataclasses.replace(run, **fields) if run is not None else RunOptions(**fields)
    except TypeError as error:
        raise TypeError(f"{error}; RunOptions fields: {', '.join(f.name for f in dataclasses.fields(RunOptions))}") from None


# -------------------------------------------------------------------------------------------- running


@dataclass
class EntryPlan:
    """One entry ready to run: its config, its samples and the iteration counts to score."""

    entry: BenchmarkConfig
    samples: list[Sample]
    iterations: list[int | None]
    samples_total: int


@dataclass
class EntryOutcome:
    """What one entry produced for one iteration count: per-sample statistics and model times, in order."""

    stats: list[ImageStats | None]  # ``None`` throughout on the format-only path
    model_s: list[float | None]
    times: dict[str, Any]


@dataclass
class _Loaded:
    index: int
    sample: Sample
    left: np.ndarray | None = None
    right: np.ndarray | None = None
    cached: dict[int | None, np.ndarray] = field(default_factory=dict)
    #: Model time stored with each cached prediction (``None`` where none was kept).
    cached_s: dict[int | None, float | None] = field(default_factory=dict)
    #: Iteration counts with neither statistics nor a cached prediction: what the method must compute.
    wanted: list[int | None] = field(default_factory=list)
    load_s: float = 0.0
    #: Predictions of an image-free method (``folder``), read in the loader thread beside the others.
    computed: dict[int | None, np.ndarray] | None = None
    compute_s: float = 0.0
    #: What the sample's cached items are keyed on (:func:`_keys`).
    keys: "_Keys | None" = None


@dataclass
class _Times:
    data_s: float = 0.0
    compute_s: float = 0.0
    eval_s: float = 0.0
    load_s: float = 0.0
    computed: int = 0
    reused_predictions: int = 0
    cached: int = 0
    #: Samples whose cached items no longer matched (issue 8 §1), by reason.
    recomputed: dict[str, int] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def recompute(self, reason: str) -> None:
        with self.lock:
            self.recomputed[reason] = self.recomputed.get(reason, 0) + 1

    def snapshot(self) -> dict[str, Any]:
        """The counters now (a worker process sends back what one sample added: :meth:`since`)."""
        with self.lock:
            values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "lock"}
            values["recomputed"] = dict(self.recomputed)
            return values

    def since(self, before: Mapping[str, Any]) -> dict[str, Any]:
        """What the counters gained since ``before`` (a :meth:`snapshot`)."""
        now = self.snapshot()
        delta = {name: now[name] - before[name] for name in now if name != "recomputed"}
        delta["recomputed"] = {k: n - before["recomputed"].get(k, 0) for k, n in now["recomputed"].items()
                               if n != before["recomputed"].get(k, 0)}
        return delta

    def add(self, delta: Mapping[str, Any]) -> None:
        """Add a worker's :meth:`since` to these counters."""
        with self.lock:
            for name, value in delta.items():
                if name == "recomputed":
                    for reason, n in value.items():
                        self.recomputed[reason] = self.recomputed.get(reason, 0) + n
                else:
                    setattr(self, name, getattr(self, name) + value)

    def to_dict(self, wall_s: float) -> dict[str, Any]:
        return {"wall_s": round(wall_s, 3), "data_wait_s": round(self.data_s, 3), "compute_s": round(self.compute_s, 3),
                "eval_s": round(self.eval_s, 3), "load_s": round(self.load_s, 3), "samples_computed": self.computed,
                "predictions_reused": self.reused_predictions, "samples_cached": self.cached,
                "samples_recomputed": sum(self.recomputed.values()), "recomputed": dict(sorted(self.recomputed.items()))}


@dataclass(frozen=True)
class _Keys:
    """What one sample's cached items are keyed on (see :mod:`ggev_eval.store`, "Identity")."""

    stats: dict[str, Any]
    prediction: dict[str, Any]


def _keys(entry: BenchmarkConfig, entry_hash: str, sample: Sample, method: Method, fingerprint: str, *,
          content: bool = False, inputs: Mapping[str, Any] | None = None) -> _Keys:
    """The keys of a sample's statistics (entry hash, fingerprint, every input file, the method's own inputs)
    and prediction (fingerprint, padding, the files a method reads). ``stat`` only, unless ``content``;
    ``inputs``: the sample's file identities taken a moment ago (re-keying on content after a read)."""
    inputs = dict(sample.input_identities() if inputs is None else inputs)
    method_inputs = getattr(method, "method_inputs", None)
    own = dict(method_inputs(sample, content=content)) if method_inputs is not None else {}
    read = {key: inputs[key] for key in PREDICTION_INPUTS if key in inputs}
    return _Keys(stats={"entry_hash": entry_hash, "method_fingerprint": fingerprint, "inputs": inputs,
                        "method_inputs": own},
                 prediction={"method_fingerprint": fingerprint, "padding": entry.padding, "inputs": read,
                             "method_inputs": own})


def recompute_lines(times: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """One line per entry that recomputed samples whose cache no longer matched (the CLI prints them)."""
    lines = []
    for name, entry_times in times.items():
        count = entry_times.get("samples_recomputed", 0)
        if not count:
            continue
        total = sum(entry_times.get(k, 0) for k in ("samples_computed", "predictions_reused", "samples_cached"))
        reasons = ", ".join(f"{reason} ({n})" for reason, n in entry_times.get("recomputed", {}).items())
        lines.append(f"recomputed {count} of {total} {name} samples whose cache no longer matched: {reasons}")
    return lines


def _predict(method: Method, sample: Sample, left, right, iterations: list[int | None]) -> dict[int | None, np.ndarray]:
    counts = [n for n in iterations if n is not None]
    if counts and isinstance(method, IterativeMethod):
        predictions = method.predict_iterations(sample, left, right, counts)
        missing = [n for n in counts if n not in predictions]
        if missing:
            raise RuntimeError(f"method {method.name!r} returned no prediction for iteration(s) {missing}")
        return {n: predictions[n] for n in counts}
    if counts and len(iterations) > 1:
        raise ValueError(f"method {method.name!r} has no iterations; an iteration sweep needs an iterative method")
    return {iterations[0]: method.predict(sample, left, right)}


def _check_prediction(method: Method, sample: Sample, prediction: Any) -> np.ndarray:
    array = np.asarray(prediction)
    if array.ndim == 3 and array.shape[0] == 1:
        array = array[0]
    if array.ndim != 2:
        raise ValueError(f"method {method.name!r} returned shape {array.shape} for {sample.id!r}, expected (H, W)")
    return array.astype(np.float32, copy=False)


def run_entry(plan: EntryPlan, method: Method, store: PredictionStore, *, progress: Progress | None = None,
              score: ScoreFn = score_sample, consumer: ConsumerFn | None = None, loaders: int = 2,
              scorers: int = 2, prefetch: int = 4, gt_cache: GroundTruthCache | None = None, pool: str = "auto",
              ) -> dict[int | None, EntryOutcome]:
    """Predict, cache and score (or, with ``consumer``, hand over) every sample of one entry.

    Under ``torchrun`` (:mod:`ggev_eval.distributed`) each rank runs its shard of the samples and the
    ranks exchange the per-image statistics: every rank returns the whole entry, in sample order.
    """
    local = functools.partial(_run_entry_local, method=method, store=store, progress=progress, score=score,
                              loaders=loaders, scorers=scorers, prefetch=prefetch, gt_cache=gt_cache, pool=pool)
    if distributed.current() is None:
        return local(plan, consumer=consumer)
    return _run_sharded(plan, local, consumer)


def _run_sharded(plan: EntryPlan, local: Callable[..., dict[int | None, EntryOutcome]],
                 consumer: ConsumerFn | None) -> dict[int | None, EntryOutcome]:
    """This rank's shard of ``plan`` through ``local``, then every rank's statistics and model times merged.

    Format-only: rank 0 hands its own predictions to ``consumer`` as they come, then, once every rank has
    cached its shard, the others' (read back from the shared cache); the other ranks hand over nothing.
    """
    ctx = distributed.current()
    assert ctx is not None
    own = distributed.shard(len(plan.samples), ctx.rank, ctx.world_size)
    part = dataclasses.replace(plan, samples=[plan.samples[i] for i in own])
    primary = distributed.is_primary()
    handover = consumer if consumer is None or primary else (lambda record: None)
    worked = [0.0]

    def work() -> tuple[list[int], dict[int | None, EntryOutcome]]:
        t0 = time.perf_counter()
        outcome = local(part, consumer=handover)
        worked[0] = time.perf_counter() - t0
        return own, outcome

    t0 = time.perf_counter()
    parts = distributed.all_ranks(work, f"{plan.entry.name}: exchanging per-image statistics")
    exchange_s = time.perf_counter() - t0 - worked[0]
    merged: dict[int | None, EntryOutcome] = {}
    for n in plan.iterations:
        stats: list[ImageStats | None] = [None] * len(plan.samples)
        model_s: list[float | None] = [None] * len(plan.samples)
        for indices, outcome in parts:
            for j, i in enumerate(indices):
                stats[i], model_s[i] = outcome[n].stats[j], outcome[n].model_s[j]
        times = distributed.merge_times([outcome[n].times for _, outcome in parts], exchange_s)
        merged[n] = EntryOutcome(stats, model_s, times)
    if consumer is not None and primary:
        others = sorted(set(range(len(plan.samples))) - set(own))
        local(dataclasses.replace(plan, samples=[plan.samples[i] for i in others]), consumer=consumer)
    return merged


def _run_entry_local(plan: EntryPlan, *, method: Method, store: PredictionStore, progress: Progress | None,
                     score: ScoreFn, consumer: ConsumerFn | None, loaders: int, scorers: int, prefetch: int,
                     gt_cache: GroundTruthCache | None, pool: str = "auto") -> dict[int | None, EntryOutcome]:
    """:func:`run_entry` in this process over every sample of ``plan``.

    Scoring: cached statistics are reused; cached predictions without statistics are scored without
    rerunning the method. With ``gt_cache``, ground truth of a reader that declares ``gt_cache_files``
    is read from / kept in that cache (the entry's ``times`` say how many samples it served). Format-only (``consumer`` given): no ground truth is loaded and nothing is
    scored; every prediction, cached or new, goes to ``consumer`` (one call at a time, in no set order),
    and the returned statistics are ``None``.
    """
    entry, samples, counts = plan.entry, plan.samples, plan.iterations
    format_only = consumer is not None
    started = time.perf_counter()
    times = _Times()
    stats: dict[int | None, list[ImageStats | None]] = {n: [None] * len(samples) for n in counts}
    model_s: dict[int | None, list[float | None]] = {n: [None] * len(samples) for n in counts}
    pending: list[int] = []
    # A sample's keys cost a stat and a path resolution of each of its files: they are taken here only for the
    # samples with cached statistics to check (a resume), the others' in the workers, in parallel.
    keys: list[_Keys | None] = []
    entry_hash = entry.hash()
    reasons: dict[int, str] = {}  # why a sample with cached items is computed again
    for index, sample in enumerate(samples):
        key = None
        done = not format_only
        for n in counts if not format_only else ():
            if not store.stats_path(entry.name, sample.id, n).is_file():
                done = False
                continue
            key = key or _keys(entry, entry_hash, sample, method, store.fingerprint)
            record, problem = store.cached_stats(entry.name, sample.id, n, key.stats)
            if record is not None:
                try:
                    stats[n][index] = ImageStats.from_dict(record["stats"])
                    model_s[n][index] = record.get("model_s")
                    continue
                except (KeyError, TypeError, ValueError, AttributeError):
                    problem = DAMAGED
            done = False
            if problem is not None:
                reasons.setdefault(index, problem)
        keys.append(key)
        if done:
            times.cached += 1
        else:
            pending.append(index)
    for reason in reasons.values():
        times.recompute(reason)

    def start_progress() -> ProgressTask:
        return (progress or Progress(enabled=False)).start(entry.name, len(samples), len(samples) - len(pending))

    consumer_lock = threading.Lock()
    gt_files = _gt_cache_files(entry.dataset) if gt_cache is not None and not format_only else ()
    gt_before = gt_cache.counts() if gt_files else None

    def prediction_path(sample: Sample, n: int | None) -> Path:
        return store.prediction_path(entry.dataset, entry.split, entry.resolution, sample.id, n)

    method_inputs = getattr(method, "method_inputs", None)

    def load(index: int) -> _Loaded:
        t0 = time.perf_counter()
        sample = samples[index]
        key = keys[index] or _keys(entry, entry_hash, sample, method, store.fingerprint)
        item = _Loaded(index, sample, keys=key)
        problem = None
        for n in counts:
            if stats[n][index] is None:
                cached, seconds, problem = store.cached_prediction(prediction_path(sample, n), item.keys.prediction)
                if cached is not None:
                    item.cached[n] = cached
                    item.cached_s[n] = seconds
        if problem is not None and index not in reasons:
            times.recompute(problem)
        item.wanted = [n for n in counts if stats[n][index] is None and n not in item.cached]
        if item.wanted and method.needs_images:
            item.left, item.right = sample.load_left(), sample.load_right()
        item.load_s = time.perf_counter() - t0
        if item.wanted and not method.needs_images:
            # Nothing to keep a device busy for: reading predictions is I/O, so it runs in the loaders too.
            t1 = time.perf_counter()
            item.computed = _predict(method, sample, None, None, item.wanted)
            item.compute_s = time.perf_counter() - t1
        if item.wanted and method_inputs is not None:
            # the method's own files were just read: key the new items on their content too (the folder method
            # hashed the bytes it decoded); the sample's own files were stat'ed a moment ago
            item.keys = _keys(entry, entry_hash, sample, method, store.fingerprint, content=True,
                              inputs=key.stats["inputs"])
        return item

    def finish(item: _Loaded, predictions: dict[int | None, np.ndarray], fresh: set[int | None]) -> None:
        t0 = time.perf_counter()
        # the ground-truth files were identified for the sample's keys a moment ago: the cache takes those
        inputs = item.keys.stats["inputs"] if item.keys is not None else None
        sample = gt_cache.bind(item.sample, gt_files, inputs) if gt_files else item.sample
        if len(predictions) > 1 and sample.has_gt and not format_only:
            # An iteration sweep scores several counts of one sample: decode its ground truth once.
            sample = dataclasses.replace(sample, _load_gt=functools.cache(sample._load_gt))
        for n, prediction in predictions.items():
            if stats[n][item.index] is not None:
                continue
            seconds = item.compute_s if n in fresh else item.cached_s.get(n)
            model_s[n][item.index] = seconds
            if n in fresh and getattr(method, "cache_predictions", True):
                store.save_prediction(prediction_path(item.sample, n), prediction, model_s=seconds,
                                      key=item.keys.prediction)
            if format_only:
                with consumer_lock:
                    consumer(PredictionRecord(entry, item.sample, n, prediction, seconds, n not in fresh))
                continue
            image_stats = score(entry, sample, prediction)
            store.save_stats(entry.name, item.sample.id, n, image_stats.to_dict(), extra={"model_s": seconds},
                             key=item.keys.stats)
            stats[n][item.index] = image_stats
        with times.lock:
            times.eval_s += time.perf_counter() - t0

    def collect(item: _Loaded, computed: dict[int | None, np.ndarray] | None) -> tuple[dict, set[int | None]]:
        """The predictions to score (cached and new) and which are new; counts the sample in ``times``."""
        predictions = dict(item.cached)
        fresh: set[int | None] = set()
        with times.lock:
            if item.wanted:
                times.compute_s += item.compute_s
                times.computed += 1
            else:
                times.reused_predictions += 1
        for n, prediction in (computed or {}).items():
            predictions[n] = _check_prediction(method, item.sample, prediction)
            fresh.add(n)
        item.left = item.right = None  # free the images before scoring
        return predictions, fresh

    def finish_and_advance(item: _Loaded, predictions: dict[int | None, np.ndarray], fresh: set[int | None]) -> None:
        finish(item, predictions, fresh)
        task.advance()

    if not method.needs_images:
        # Nothing runs on the calling thread (no device to feed): each worker reads, scores and caches whole
        # samples, so every core is busy from the first sample to the last with no hand-off between stages.
        def whole(index: int) -> None:
            item = load(index)
            with times.lock:
                times.load_s += item.load_s
            finish(item, *collect(item, item.computed))

        if not format_only and _use_processes(pool, scorers, len(pending)):
            def whole_remote(index: int) -> tuple[dict, dict, dict[str, Any], dict[str, int] | None]:
                """In a worker process: one sample, and what it added to the counters the parent keeps."""
                before, gt_counts = times.snapshot(), gt_cache.counts() if gt_cache is not None else None
                whole(index)
                gt_delta = None if gt_counts is None else {k: v - gt_counts[k] for k, v in gt_cache.counts().items()}
                return ({n: stats[n][index] for n in counts}, {n: model_s[n][index] for n in counts},
                        times.since(before), gt_delta)

            def merge(index: int, result: tuple[dict, dict, dict[str, Any], dict[str, int] | None]) -> None:
                sample_stats, sample_model_s, delta, gt_delta = result
                for n in counts:
                    stats[n][index], model_s[n][index] = sample_stats[n], sample_model_s[n]
                times.add(delta)
                if gt_delta is not None and gt_cache is not None:
                    gt_cache.add_counts(gt_delta)
                task.advance()

            with ForkedWorkers(whole_remote, min(scorers, len(pending)), setup=_worker_setup,
                               describe=lambda index: f"{entry.name} sample {samples[index].id!r}") as workers:
                task = start_progress()  # after the fork: a rich bar's refresh thread is the parent's only
                try:
                    workers.run(pending, merge)
                finally:
                    task.close()
            return _outcomes(started, times, gt_cache, gt_before, counts, stats, model_s)

        def whole_and_advance(index: int) -> None:
            whole(index)
            task.advance()

        from concurrent.futures import ThreadPoolExecutor  # the thread paths only: ~15 ms of start-up with logging

        task = start_progress()
        threads = ThreadPoolExecutor(max_workers=max(1, scorers), thread_name_prefix="ggev-score")
        try:
            for future in [threads.submit(whole_and_advance, index) for index in pending]:
                future.result()
        finally:
            # On an interrupt, samples being scored still reach the cache (resume relies on it); the rest wait.
            threads.shutdown(wait=True, cancel_futures=True)
            task.close()
        return _outcomes(started, times, gt_cache, gt_before, counts, stats, model_s)

    from concurrent.futures import ThreadPoolExecutor

    task = start_progress()
    load_pool = ThreadPoolExecutor(max_workers=max(1, loaders), thread_name_prefix="ggev-load")
    score_pool = ThreadPoolExecutor(max_workers=max(1, scorers), thread_name_prefix="ggev-score")
    loading: deque[Future] = deque()
    scoring: deque[Future] = deque()
    queue = iter(pending)
    warmup = getattr(method, "warmup", None)
    try:
        for index in queue:
            loading.append(load_pool.submit(load, index))
            if len(loading) >= prefetch:
                break
        while loading:
            t0 = time.perf_counter()
            item: _Loaded = loading.popleft().result()
            times.data_s += time.perf_counter() - t0
            times.load_s += item.load_s
            nxt = next(queue, None)
            if nxt is not None:
                loading.append(load_pool.submit(load, nxt))
            computed = item.computed
            if item.wanted and computed is None:
                if warmup is not None:
                    # Untimed: CUDA context, kernel selection and allocator settle on a real input first.
                    warmup(item.sample, item.left, item.right)
                    warmup = None
                t0 = time.perf_counter()
                computed = _predict(method, item.sample, item.left, item.right, item.wanted)
                item.compute_s = time.perf_counter() - t0
            predictions, fresh = collect(item, computed)
            while len(scoring) >= 2 * max(1, scorers):
                scoring.popleft().result()
            scoring.append(score_pool.submit(finish_and_advance, item, predictions, fresh))
        while scoring:
            scoring.popleft().result()
    finally:
        load_pool.shutdown(wait=True, cancel_futures=True)
        # Let every computed prediction reach the cache even on an interrupt (at most 2 x scorers are
        # queued): that is what resume relies on.
        score_pool.shutdown(wait=True, cancel_futures=False)
        task.close()
    return _outcomes(started, times, gt_cache, gt_before, counts, stats, model_s)


#: How an image-free method's whole samples run: ``"auto"`` (worker processes where :func:`_use_processes`
#: allows, else threads), ``"processes"`` (forked workers wherever the platform forks) or ``"threads"``.
POOLS = ("auto", "processes", "threads")


def _use_processes(pool: str, workers: int, samples: int) -> bool:
    """Whether whole samples run in forked worker processes rather than threads.

    ``auto`` forks only where it pays and is safe: two or more workers and samples, a platform that forks
    (:func:`ggev_eval.workers.fork_available`: not Windows or macOS), no torch in the process (a model method,
    or torchrun's process group: their threads are not fork-safe) and not under torchrun.
    """
    if pool not in POOLS:
        raise ValueError(f"pool must be one of {', '.join(POOLS)}, got {pool!r}")
    if pool == "threads" or not fork_available() or workers < 2 or samples < 2:
        return False
    return pool == "processes" or ("torch" not in sys.modules and distributed.current() is None)


#: glibc malloc tunables a scoring worker sets (:func:`ggev.heap.set_malloc_options`): freed arrays stay
#: mapped for the next sample.
_WORKER_MALLOC = {"mmap_threshold": 32 << 20, "trim_threshold": 128 << 20}


def _worker_setup() -> None:
    """In each worker process: OpenCV single-threaded (the workers are the parallelism; forked pools of its own
    would oversubscribe the cores), and glibc's allocator told to keep freed memory.

    A sample allocates ~11 MB of short-lived arrays (decoded maps, masks, temporaries); by default glibc maps
    each large one afresh and unmaps it on free, so every sample first-touches every page again: ~2,800 page
    faults a sample, a quarter of a warm sample's CPU time in the kernel. Serving them from a heap that is not
    trimmed reuses the pages (``mallopt``; a no-op where the C library is not glibc)."""
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        cv2.setNumThreads(0)
    from ggev.heap import set_malloc_options  # torch-free (ggev's names import lazily)

    set_malloc_options(**_WORKER_MALLOC)


def _outcomes(started: float, times: _Times, gt_cache: GroundTruthCache | None, gt_before: dict[str, int] | None,
              counts: list[int | None], stats: dict, model_s: dict) -> dict[int | None, EntryOutcome]:
    """One :class:`EntryOutcome` per iteration count, with the entry's times (and ground-truth cache counts)."""
    timing = times.to_dict(time.perf_counter() - started)
    if gt_cache is not None and gt_before is not None:
        timing["gt_cache"] = {k: v - gt_before[k] for k, v in gt_cache.counts().items()}
    return {n: EntryOutcome(list(stats[n]), list(model_s[n]), timing) for n in counts}


def _gt_cache_files(dataset: str) -> tuple[str, ...]:
    """The reader's ``gt_cache_files`` (none for a dataset without a registered reader)."""
    try:
        return tuple(datasets.get_reader(dataset).gt_cache_files)
    except KeyError:
        return ()


def _list_samples(entry: BenchmarkConfig, data_root, root_overrides) -> list[Sample]:
    root = datasets.resolve_root(entry.dataset, data_root, root_overrides)
    reader = datasets.get_reader(entry.dataset)
    return reader.list_samples(root, entry.split, **entry.reader_options())


def plan_entries(protocol: ProtocolConfig, *, data_root=None, root_overrides: Mapping[str, Any] | None = None,
                 only: Sequence[str] | None = None, limit: int | None = None, iterations: int | None = None,
                 sweep: Sequence[int] | None = None, split: str | None = None,
                 list_samples: Callable[[BenchmarkConfig], list[Sample]] | None = None) -> list[EntryPlan]:
    """Resolve roots and list samples for the selected entries (fails before any model is loaded).

    Args:
        iterations: Override the protocol's iteration count (recorded in the results).
        sweep: Score every one of these iteration counts from one forward (iterative methods only).
        split: Run this split instead of the entries' own (``testing`` for a submission; format-only).
        limit: Evaluate only the first ``limit`` samples of each split (deterministic order).
    """
    entries = protocol.select(list(only)) if only else list(protocol.benchmarks.values())
    if split is not None:
        entries = [dataclasses.replace(entry, split=split) for entry in entries]
    plans = []
    for entry in entries:
        samples = list_samples(entry) if list_samples else _list_samples(entry, data_root, root_overrides or {})
        total = len(samples)
        if limit is not None:
            samples = samples[:limit]
        if sweep:
            counts: list[int | None] = sorted(set(int(n) for n in sweep))
        else:
            n = iterations if iterations is not None else entry.iterations
            counts = [n]
        plans.append(EntryPlan(entry, samples, counts, total))
    return plans


def _plans(protocol: ProtocolConfig, run: RunOptions, **extra: Any) -> list[EntryPlan]:
    return plan_entries(protocol, data_root=run.data_root, root_overrides=run.root_overrides, only=run.only,
                        limit=run.limit, iterations=run.iterations, **extra)


def _effective_iterations(method: Method, n: int | None) -> int | None:
    return n if isinstance(method, IterativeMethod) else None


def _configure(method: Method, plan: EntryPlan) -> None:
    """Hand the entry's iterations and padding to a method that takes them (``configure``, see methods.base)."""
    configure = getattr(method, "configure", None)
    if configure is not None:
        iterations = plan.iterations[0] if len(plan.iterations) == 1 else None
        configure(EntrySettings(iterations=iterations, padding=plan.entry.padding))


@contextmanager
def _open_store(protocol_name: str, protocol_hash: str, method: Method, out_dir: Path,
                fresh: bool) -> Iterator[tuple[PredictionStore, dict]]:
    """Lock the run folder (one run per ``--out``, :mod:`ggev_eval.runlock`) and open its cache, for the
    whole run: every evaluating path (eval, zero-shot, sweep, format-only/submit) opens its store here.

    Under torchrun rank 0 holds the lock and prepares the cache (``--fresh``), then the other ranks open
    it (:func:`ggev_eval.distributed.run_folder`, :func:`~ggev_eval.distributed.primary_first`)."""
    out_dir = check_out_dir(out_dir)
    method_provenance = {"name": method.name, **dict(method.provenance())}

    def open_store() -> PredictionStore:
        return PredictionStore(out_dir, protocol_name=protocol_name, protocol_hash=protocol_hash,
                               method_name=method.name, method_provenance=method_provenance,
                               fresh=fresh and distributed.is_primary())

    with distributed.run_folder(out_dir):
        yield distributed.primary_first(open_store, "opening the run folder's cache"), method_provenance


def _run_plans(protocol: ProtocolConfig, method: Method, store: PredictionStore, method_provenance: dict,
               plans: Sequence[EntryPlan], run: RunOptions) -> dict[int | None, RunResult]:
    """Run every plan and build one :class:`RunResult` per iteration count (one count unless sweeping)."""
    started_at, t0 = utc_now(), time.perf_counter()
    gt_cache = GroundTruthCache() if run.gt_cache else None
    ranks = distributed.rank_devices(method)
    per_count: dict[int | None, dict[str, BenchmarkResult]] = {}
    times: dict[str, Any] = {}
    for plan in plans:
        plan = EntryPlan(plan.entry, plan.samples, [_effective_iterations(method, n) for n in plan.iterations],
                         plan.samples_total)
        _configure(method, plan)
        outcome = run_entry(plan, method, store, progress=run.progress, score=run.score, loaders=run.loaders,
                            scorers=run.scorers, gt_cache=gt_cache, pool=run.pool)
        entry = plan.entry
        sample_ids = [s.id for s in plan.samples]
        for n, result in outcome.items():
            values, per_image, region_share, skipped, notes = aggregate_entry(entry, sample_ids, result.stats)
            extra_notes = list(entry.notes) + notes
            if n != entry.iterations and n is not None:
                extra_notes.append(f"iterations overridden: the protocol says {entry.iterations}, this run used {n}")
            if plan.samples_total != len(plan.samples):
                extra_notes.append(f"subset: the first {len(plan.samples)} of {plan.samples_total} samples (--limit)")
            per_count.setdefault(n, {})[entry.name] = BenchmarkResult(
                name=entry.name, title=entry.title, dataset=entry.dataset, split=entry.split,
                resolution=entry.resolution, aggregation=entry.aggregation.to_dict(), headline=entry.headline,
                metrics=values, per_image=per_image, region_share=region_share, skipped=skipped,
                notes=extra_notes, iterations=n, samples_total=plan.samples_total, times=result.times,
                model_s=result.model_s if run.model_time else None,
            )
            times[entry.name] = result.times
    elapsed = time.perf_counter() - t0
    finished = utc_now()
    results = {}
    for n, benchmarks in per_count.items():
        used = {name: bench.iterations for name, bench in benchmarks.items()}
        provenance = run_provenance(method_provenance, started=started_at, finished=finished, elapsed_s=elapsed,
                                    times=times, argv=run.argv, iterations=used)
        if ranks is not None:
            provenance["distributed"] = {**distributed.current().describe(), "ranks": ranks}
        results[n] = RunResult(protocol=protocol.resolved(), provenance=provenance, benchmarks=benchmarks)
    return results


def evaluate(protocol: ProtocolConfig, method: Method, out_dir: str | os.PathLike[str], run: RunOptions | None = None,
             *, plans: Sequence[EntryPlan] | None = None, **fields: Any) -> RunResult:
    """Run ``method`` on a protocol's entries and write ``results.json`` + ``per_image.csv`` into ``out_dir``.

    ``run`` says how (:class:`RunOptions`); keyword ``fields`` are a shorthand for its fields
    (``evaluate(p, m, out, limit=2)``). Sample listing happens first for every entry, so a missing dataset
    fails before any computation. The result is the same whether the run was interrupted and resumed or not.
    """
    run = _options(run, fields)
    out_dir = Path(out_dir)
    if plans is None:
        plans = _plans(protocol, run)
    if any(len(plan.iterations) != 1 for plan in plans):
        raise ValueError("evaluate() scores one iteration count per entry; use evaluate_sweep() for several")
    with _open_store(protocol.name, protocol.hash, method, out_dir, run.fresh) as (store, provenance):
        results = _run_plans(protocol, method, store, provenance, plans, run)
        if not results:  # no plan at all
            results = {None: RunResult(protocol=protocol.resolved(), provenance={}, benchmarks={})}
        if len(results) != 1:
            raise ValueError("protocol entries ran with different iteration counts; run them separately")
        (result,) = results.values()
        if distributed.is_primary():  # under torchrun every rank holds the result; rank 0 writes it
            write_results(out_dir, result, merge=bool(run.only))  # --only: keep the folder's other entries (same run)
    return result


def evaluate_sweep(protocol: ProtocolConfig, method: IterativeMethod, out_dir: str | os.PathLike[str],
                   iterations: Sequence[int], run: RunOptions | None = None, *,
                   list_samples: Callable[[BenchmarkConfig], list[Sample]] | None = None,
                   **fields: Any) -> dict[int, RunResult]:
    """Score several iteration counts from one forward per sample (an iteration sweep).

    Every count's predictions and statistics are cached side by side in ``out_dir/cache``; each count's
    results go to ``out_dir/it<N>/results.json`` and ``per_image.csv`` (the same contract as a plain run).
    ``run``/``fields`` as in :func:`evaluate` (``run.iterations`` is ignored: ``iterations`` are swept).
    """
    run = _options(run, fields)
    if not isinstance(method, IterativeMethod):
        raise TypeError(f"method {method.name!r} has no iterations to sweep")
    counts = sorted({int(n) for n in iterations})
    if not counts or counts[0] < 1:
        raise ValueError(f"iteration counts must be >= 1, got {list(iterations)}")
    out_dir = Path(out_dir)
    plans = plan_entries(protocol, data_root=run.data_root, root_overrides=run.root_overrides, only=run.only,
                         limit=run.limit, sweep=counts, list_samples=list_samples)
    with _open_store(protocol.name, protocol.hash, method, out_dir, run.fresh) as (store, provenance):
        results = _run_plans(protocol, method, store, provenance, plans, run)
        for n, result in results.items():
            if distributed.is_primary():
                write_results(out_dir / f"it{n}", result)
    return results  # type: ignore[return-value]


@dataclass
class FormatOnlyEntry:
    """One entry of a format-only run: its config (with the split that ran), sample ids and model times."""

    entry: BenchmarkConfig
    sample_ids: list[str]
    model_s: list[float | None]
    times: dict[str, Any]


@dataclass
class FormatOnlyResult:
    """What :func:`predict_only` ran: the method's provenance and, per entry, samples and model times."""

    provenance: dict[str, Any]
    entries: dict[str, FormatOnlyEntry]


def predict_only(protocol: ProtocolConfig | None, method: Method, out_dir: str | os.PathLike[str],
                 run: RunOptions | None = None, *, consumer: ConsumerFn, split: str | None = None,
                 plans: Sequence[EntryPlan] | None = None, binding: tuple[str, str] | None = None,
                 **fields: Any) -> FormatOnlyResult:
    """The format-only path: predict every sample of the entries (of ``split``, e.g. ``testing``), no scoring.

    Ground truth is never loaded, so test splits run. Predictions and their model times are cached in
    ``out_dir/cache`` exactly as in :func:`evaluate` (a rerun reuses them; the same ``--out`` as an
    evaluation of the same protocol shares them) and each one, cached or new, is handed to ``consumer``
    as a :class:`PredictionRecord` (one call at a time, from a worker thread, in no set order). Nothing
    else is written; the consumer writes what it needs (a submission archive). Under torchrun only
    rank 0's consumer is called, with every rank's predictions (the others' read back from the cache).

    ``binding`` is the ``(name, hash)`` the cache is bound to, default the protocol's; a submission binds
    its own format-only entries (its ``plans``; ``protocol`` may then be ``None``).
    """
    run = _options(run, fields)
    out_dir = Path(out_dir)
    if plans is None or binding is None:
        if protocol is None:
            raise ValueError("predict_only() needs a protocol, or plans and a binding")
        plans = _plans(protocol, run, split=split) if plans is None else plans
        binding = (protocol.name, protocol.hash) if binding is None else binding
    entries: dict[str, FormatOnlyEntry] = {}
    with _open_store(*binding, method, out_dir, run.fresh) as (store, method_provenance):
        for plan in plans:
            if len(plan.iterations) != 1:
                raise ValueError("predict_only() runs one iteration count per entry")
            plan = EntryPlan(plan.entry, plan.samples, [_effective_iterations(method, n) for n in plan.iterations],
                             plan.samples_total)
            _configure(method, plan)
            (outcome,) = run_entry(plan, method, store, progress=run.progress, consumer=consumer,
                                   loaders=run.loaders, scorers=run.scorers).values()
            entries[plan.entry.name] = FormatOnlyEntry(plan.entry, [s.id for s in plan.samples], outcome.model_s,
                                                       outcome.times)
    return FormatOnlyResult(provenance=method_provenance, entries=entries)
