"""The interface every method adapter implements (a network, a classical baseline, a folder of predictions).

The runner owns batching, background loading, caching and scoring; an adapter only turns one sample into a
disparity map at the sample's own resolution. Adapters that do not look at the images (``folder``) say so
with ``needs_images = False`` and the runner never decodes them; their ``predict`` runs with the rest of a
sample's work in the runner's worker processes (forked, where the platform allows) or threads, so it must not
rely on state kept in the adapter object between samples. An adapter whose predictions are files already may set ``cache_predictions = False`` (read
with ``getattr``, default ``True``): the runner then caches only the per-image statistics, not a second
copy of each map.

Options: an adapter declares ``OPTIONS`` (a tuple of :class:`~ggev_eval.methods.options.Option`), one per
constructor keyword the user may set; the CLI generates flags and ``--method-option`` from them.

Per-sample inputs: a method that reads files of its own for each sample (``folder``: the prediction file)
may define ``method_inputs(sample, *, content) -> {name: identity}`` (read with ``getattr``), the
:func:`~ggev_eval.io.identity.file_identity` of each such file (``content=True``: with its sha256, asked for
when the sample is computed, i.e. when the file is read anyway). The cache keys the sample's items on them
beside the sample's own files, so a regenerated file recomputes that sample.

Per entry: before a protocol entry runs, the runner calls the adapter's ``configure(settings)`` when it has
one (read with ``getattr``), with the entry's :class:`EntrySettings` (iterations, padding). A network pads
its inputs to ``settings.padding`` instead of a multiple of its own choosing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np

from ggev_eval.datasets.base import Sample


@dataclass(frozen=True)
class EntrySettings:
    """What a protocol entry asks of a method (``iterations``/``padding`` in the protocol file).

    Attributes:
        iterations: Refinement iterations for iterative methods (``None``: the protocol leaves it to the method).
        padding: Networks pad both image sides to a multiple of this (the official scripts' ``divis_by``).
    """

    iterations: int | None = None
    padding: int = 32


@runtime_checkable
class Method(Protocol):
    """A stereo method as the runner sees it."""

    #: Short name used in results and reports (``ggev``, ``sgbm``, ``folder``).
    name: str
    #: Whether ``predict`` needs the decoded images; ``False`` lets the runner skip decoding them.
    needs_images: bool

    def provenance(self) -> Mapping[str, Any]:
        """Everything that identifies the predictions: parameters, checkpoint sha256, versions, device, dtype."""
        ...

    def predict(self, sample: Sample, left: np.ndarray | None, right: np.ndarray | None) -> np.ndarray:
        """Disparity for ``sample`` as float32 (H, W) at the sample's resolution.

        ``left``/``right`` are (H, W, 3) uint8 RGB, or ``None`` when ``needs_images`` is false. Invalid
        pixels are returned as the method produces them (``inf``/``NaN``/negative); the protocol's
        invalid-prediction rule decides what they mean.
        """
        ...


@runtime_checkable
class IterativeMethod(Method, Protocol):
    """A method that returns every refinement iteration's prediction from one forward (iteration sweeps)."""

    def predict_iterations(
        self, sample: Sample, left: np.ndarray, right: np.ndarray, iterations: list[int]
    ) -> dict[int, np.ndarray]:
        """Predictions after each requested iteration count, all from a single forward with max(iterations)."""
        ...
