"""The run directory's prediction cache: every prediction and per-image statistic, written atomically.

An evaluation that is interrupted resumes where it stopped and gives the same result, because every
finished sample left complete files (written with :mod:`ggev_eval.io.atomic`, so a file that exists is
whole): the prediction as float32 ``.npy`` and its per-image statistics as JSON (exact: JSON keeps every
float bit). Layout under ``<out>/cache/`` (:func:`layout_files` knows it; nothing else is ever deleted)::

    manifest.json                                     schema, protocol name + hash, method name + fingerprint
    predictions/<dataset>/<split>[@<res>]/<iters>/<sample>.npy
    predictions/<dataset>/<split>[@<res>]/<iters>/<sample>.json    {"model_s", "key"} of that prediction
    stats/<entry>/<iters>/<sample>.json               {"sample", "stats", "model_s", "key"}
    model_times/<entry>/<sample>.json                 a submission's measured model times

``<iters>`` is ``it<N>`` or ``default`` (methods without iterations), so an iteration sweep caches every
count side by side; ``<sample>`` is the sample id percent-encoded into one file name.

Identity (issue 8 §1). Every cached item records the ``key`` it was computed under: the method
fingerprint, the protocol entry's hash (statistics) or the padding (predictions), and the identity of
the sample's input files (resolved path, size, mtime: :mod:`ggev_eval.io.identity`), plus the method's
own per-sample inputs (the folder method's prediction file, with its sha256). An item is reused only when
its key matches the run's, so a missing or foreign manifest can never bind old items to a new run, and
a changed input recomputes that sample (the runner counts how many and why). The manifest still pins the
protocol hash and the method fingerprint for the whole folder: a different method or protocol is refused
with a clear message instead of mixing caches.

The manifest is written (exclusively) just before the first item, not when the store is opened: a run
that fails before finishing any sample (a missing option, a missing file) leaves no manifest behind that
would refuse the corrected command as "another method". Removing it on failure instead would not survive
a killed process; writing it late does, and costs nothing because every item carries its own key.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import threading
from pathlib import Path
from typing import Any, Mapping
from urllib.parse import quote

import numpy as np

from ggev_eval.errors import InputError, UserError
from ggev_eval.io.atomic import atomic_path, atomic_write_json
from ggev_eval.io.json_safe import jsonable
from ggev_eval.protocol import canonical_json

__all__ = ["CACHE_SCHEMA", "StoreMismatchError", "ForeignFilesError", "PredictionStore", "method_fingerprint",
           "sample_filename", "identity_changes", "key_problem", "layout_files", "discard_cache", "item_problem",
           "check_out_dir", "DAMAGED"]

#: Bumped on every change to what is cached or how it is keyed (history in docs/results.md, "The cache").
CACHE_SCHEMA = "ggev-eval/cache/4"

#: The reason given for a cached item that cannot be read back (truncated, not JSON, wrong structure).
DAMAGED = "damaged cached item"


class StoreMismatchError(UserError, RuntimeError):
    """The run directory holds a cache written by another method, protocol or cache version."""


class ForeignFilesError(UserError, RuntimeError):
    """The cache folder holds files the store did not write: nothing is deleted, they are listed."""


def method_fingerprint(provenance: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of a method's provenance (parameters, checkpoint sha256, device, dtype)."""
    return hashlib.sha256(canonical_json(jsonable(provenance)).encode()).hexdigest()


def sample_filename(sample_id: str) -> str:
    """One safe file name for a sample id (``A/0000/0006`` -> ``A%2F0000%2F0006``), reversible with unquote."""
    name = quote(sample_id, safe="-_.")
    return name if not name.startswith(".") else "%2E" + name[1:]


def _iters_dir(iterations: int | None) -> str:
    return "default" if iterations is None else f"it{int(iterations)}"


# ------------------------------------------------------------------------------------------ identity


def identity_changes(recorded: Any, current: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Names of the input files whose identity differs (added, removed, other path, size, mtime or sha256).

    A sha256 is compared only where both sides have one (it is taken where a file is read anyway), so a
    stat-only identity taken on resume matches the hashed one recorded when the sample was computed.
    """
    if not isinstance(recorded, Mapping):
        return sorted(current) or ["inputs"]
    changed = []
    for name in sorted(set(recorded) | set(current)):
        old, new = recorded.get(name), current.get(name)
        if not isinstance(old, Mapping) or new is None:
            changed.append(name)
            continue
        if any(old.get(field) != new.get(field) for field in ("path", "size", "mtime_ns")):
            changed.append(name)
        elif "sha256" in old and "sha256" in new and old["sha256"] != new["sha256"]:
            changed.append(name)
    return changed


def key_problem(recorded: Any, wanted: Mapping[str, Any]) -> str | None:
    """Why a cached item's ``key`` does not match the run's (``None``: it matches), in a few words."""
    if not isinstance(recorded, Mapping):
        return "no identity recorded"
    if recorded.get("method_fingerprint") != wanted["method_fingerprint"]:
        return "method fingerprint differs"
    for field, words in (("entry_hash", "protocol entry changed"), ("padding", "padding changed")):
        if field in wanted and recorded.get(field) != wanted[field]:
            return words
    changed = identity_changes(recorded.get("inputs"), wanted.get("inputs", {}))
    changed += identity_changes(recorded.get("method_inputs", {}), wanted.get("method_inputs", {}))
    return f"{', '.join(changed)} changed" if changed else None


# ------------------------------------------------------------------------------------------- layout

_TEMP = re.compile(r"^\..+\.[0-9a-f]{12}\.tmp(\.[^/]*)?$")  # io.atomic's temporary names
_ITERS = re.compile(r"^(default|it\d+)$")
#: Top-level folder -> (depth of its files below the cache root, allowed suffixes, depth of the <iters> part).
_TREES = {"predictions": (5, (".npy", ".json"), 4), "stats": (4, (".json",), 3), "model_times": (3, (".json",), None)}


def _ours(parts: tuple[str, ...]) -> bool:
    """Whether a file at ``parts`` (relative to the cache root) is one the store writes."""
    if _TEMP.match(parts[-1]):
        return len(parts) == 1 or _ours(parts[:-1] + ("x.json",)) or _ours(parts[:-1] + ("x.npy",))
    if len(parts) == 1:
        return parts[0] == "manifest.json"
    tree = _TREES.get(parts[0])
    if tree is None:
        return False
    depth, suffixes, iters = tree
    return (len(parts) == depth and parts[-1].endswith(suffixes)
            and (iters is None or bool(_ITERS.match(parts[iters - 1]))))


def _everything(folder: Path) -> list[Path]:
    """Every file under a foreign folder (the folder itself if it is a link or empty), links not followed."""
    if folder.is_symlink():
        return [folder]
    found = [Path(d) / name for d, _, names in os.walk(folder, followlinks=False) for name in names]
    found += [Path(d) / name for d, subdirs, _ in os.walk(folder, followlinks=False) for name in subdirs
              if (Path(d) / name).is_symlink()]
    return found or [folder]


def layout_files(root: str | os.PathLike[str]) -> tuple[list[Path], list[Path], list[Path]]:
    """``(files, folders, foreign)`` under a cache root: the store's own files and folders, and the rest.

    Symbolic links are never followed and always foreign (deleting through one could reach anything).
    Folders are listed deepest first, so removing them in order empties the tree.
    """
    root = Path(root)
    files: list[Path] = []
    folders: list[Path] = []
    foreign: list[Path] = []
    if not root.is_dir() or root.is_symlink():
        return files, folders, ([root] if root.is_symlink() or root.exists() else [])
    for directory, subdirs, names in os.walk(root, topdown=True, followlinks=False):
        base = Path(directory)
        for name in sorted(subdirs):
            path = base / name
            rel = path.relative_to(root).parts
            tree = _TREES.get(rel[0])
            if path.is_symlink() or tree is None or len(rel) >= tree[0]:
                foreign.extend(_everything(path))
                subdirs.remove(name)
        for name in sorted(names):
            path = base / name
            if path.is_symlink() or not path.is_file() or not _ours(path.relative_to(root).parts):
                foreign.append(path)
            else:
                files.append(path)
        if base != root:
            folders.append(base)
    folders.sort(key=lambda p: len(p.parts), reverse=True)
    return files, folders, sorted(foreign)


def discard_cache(root: str | os.PathLike[str], *, flag: str = "--fresh") -> int:
    """Delete the store's own files and folders under ``root`` (``<out>/cache``); returns how many files.

    Raises:
        ForeignFilesError: anything else is there; nothing is deleted and up to 10 of them are listed.
    """
    root = Path(root)
    files, folders, foreign = layout_files(root)
    if foreign:
        shown = ", ".join(str(p.relative_to(root)) if p != root else str(p) for p in foreign[:10])
        more = f" and {len(foreign) - 10} more" if len(foreign) > 10 else ""
        raise ForeignFilesError(f"{root}: holds {len(foreign)} file(s) the cache did not write ({shown}{more}); "
                                f"{flag} deletes only the cache's own files: move them away first")
    for path in files:
        path.unlink(missing_ok=True)
    for folder in [*folders, root]:
        try:
            folder.rmdir()
        except FileNotFoundError:
            pass
    return len(files)


def check_out_dir(path: str | os.PathLike[str], *, flag: str | None = "--out") -> Path:
    """``path`` as a run directory, refused before any work when it is empty, a file, or under a file.

    Raises:
        InputError: the one-line reason, naming ``flag`` (``None``: the caller names it, as argparse does).
    """
    lead = f"{flag} " if flag else ""
    text = os.fspath(path)
    if not text.strip():
        raise InputError(f"{lead}is empty: name a run directory (e.g. --out reports/run)")
    folder = Path(text).expanduser()
    for candidate in (folder, *folder.parents):
        if candidate.is_dir():
            break
        if candidate.exists() or candidate.is_symlink():
            if candidate == folder:
                raise InputError(f"{lead}{folder}: is a file, not a directory (name a run directory)")
            raise InputError(f"{lead}{folder}: lies under {candidate}, which is a file, not a directory")
    return folder


def _read_json(path: Path) -> Any:
    """A cached JSON file's content, or :data:`DAMAGED` when it cannot be read back."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        return DAMAGED


class PredictionStore:
    """The cache of one run directory, bound to one protocol hash and one method fingerprint.

    Args:
        run_dir: The run's ``--out`` directory; the cache lives in ``run_dir/cache``.
        protocol_name: Shown in mismatch messages.
        protocol_hash: :attr:`ProtocolConfig.hash` of the protocol being run.
        method_name: Shown in mismatch messages.
        method_provenance: What identifies the predictions; its fingerprint keys the cache.
        fresh: Discard an existing cache (the store's own files only, see :func:`discard_cache`) instead
            of refusing a mismatching one.

    The caller holds the run folder's lock (:func:`ggev_eval.runlock.run_lock`; the runner does).
    """

    def __init__(self, run_dir: str | Path, *, protocol_name: str, protocol_hash: str, method_name: str,
                 method_provenance: Mapping[str, Any], fresh: bool = False) -> None:
        self.root = Path(run_dir) / "cache"
        self.fingerprint = method_fingerprint(method_provenance)
        manifest = {
            "schema": CACHE_SCHEMA,
            "protocol": protocol_name,
            "protocol_hash": protocol_hash,
            "method": method_name,
            "method_fingerprint": self.fingerprint,
            "method_provenance": jsonable(method_provenance),
        }
        path = self.root / "manifest.json"
        if fresh and (self.root.exists() or self.root.is_symlink()):
            discard_cache(self.root)
        self._written = False
        self._guard = threading.Lock()
        if path.is_file():
            self._check(self._read_manifest(path), manifest, path)
            self._written = True
        self.resumed = self._written
        self.manifest = manifest

    @staticmethod
    def _read_manifest(path: Path) -> Mapping[str, Any]:
        existing = _read_json(path)
        if not isinstance(existing, dict):
            raise StoreMismatchError(f"{path}: unreadable cache manifest (not a JSON object); "
                                     f"`ggev-eval cache verify --repair {path.parent.parent}` or --fresh discards it")
        return existing

    def ensure_manifest(self) -> None:
        """Write the manifest if this folder has none yet (exclusively: an existing one is checked instead)."""
        if self._written:
            return
        with self._guard:
            if self._written:
                return
            path = self.root / "manifest.json"
            try:
                atomic_write_json(path, self.manifest, exclusive=True)  # an existing one is never overwritten
            except FileExistsError:
                self._check(self._read_manifest(path), self.manifest, path)
            self._written = True

    @staticmethod
    def _check(existing: Mapping[str, Any], wanted: Mapping[str, Any], path: Path) -> None:
        if existing.get("schema") != CACHE_SCHEMA:
            raise StoreMismatchError(
                f"{path.parent}: cache schema {existing.get('schema')!r} is not this version's {CACHE_SCHEMA!r}; "
                f"pass --fresh to discard that cache (or choose another --out)")
        problems = []
        if existing.get("protocol_hash") != wanted["protocol_hash"]:
            problems.append(
                f"protocol {existing.get('protocol')!r} (hash {str(existing.get('protocol_hash'))[:12]}) vs "
                f"{wanted['protocol']!r} (hash {wanted['protocol_hash'][:12]})")
        if existing.get("method_fingerprint") != wanted["method_fingerprint"]:
            old = existing.get("method_provenance", {})
            new = wanted["method_provenance"]
            changed = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k)) if isinstance(old, Mapping) else []
            detail = f"; differing: {', '.join(changed)}" if changed else ""
            problems.append(
                f"method {existing.get('method')!r} (fingerprint {str(existing.get('method_fingerprint'))[:12]}) vs "
                f"{wanted['method']!r} (fingerprint {wanted['method_fingerprint'][:12]}){detail}")
        if problems:
            raise StoreMismatchError(
                f"{path.parent.parent} holds predictions from another run ({'; '.join(problems)}); "
                f"refusing to mix them: choose another --out, or pass --fresh to discard that cache")

    # ------------------------------------------------------------------------------------- predictions

    def prediction_path(self, dataset: str, split: str, resolution: str | None, sample_id: str,
                        iterations: int | None) -> Path:
        """Where the prediction for one sample lives (predictions depend on the method and input only)."""
        split_dir = split if resolution is None else f"{split}@{resolution}"
        return self.root / "predictions" / dataset / split_dir / _iters_dir(iterations) / f"{sample_filename(sample_id)}.npy"

    def load_prediction(self, path: Path) -> np.ndarray | None:
        """The cached prediction at ``path`` (no key check), ``None`` when absent; damage is an error."""
        if not path.is_file():
            return None
        array = _read_array(path)
        if isinstance(array, str):
            raise StoreMismatchError(f"{path}: {array}; `ggev-eval cache verify --repair` drops it")
        return array

    def cached_prediction(self, path: Path, key: Mapping[str, Any]) -> tuple[np.ndarray | None, float | None, str | None]:
        """``(prediction, model_s, problem)`` for the cached prediction at ``path`` under ``key``.

        ``(None, None, None)``: nothing usable is cached (absent, or a write that was cut off before its
        sidecar); ``problem`` says why a cached prediction is not used (``DAMAGED``, ``"left changed"``,
        ``"method fingerprint differs"`` ...): the sample is recomputed.
        """
        sidecar = path.with_suffix(".json")
        if not path.is_file() or not sidecar.is_file():
            return None, None, None
        record = _read_json(sidecar)
        if not isinstance(record, dict) or not isinstance(record.get("model_s"), (int, float, type(None))):
            return None, None, DAMAGED
        problem = key_problem(record.get("key"), key)
        if problem is not None:
            return None, None, problem
        array = _read_array(path)
        if isinstance(array, str):
            return None, None, DAMAGED
        model_s = record.get("model_s")
        return array, None if model_s is None else float(model_s), None

    def save_prediction(self, path: Path, disparity: np.ndarray, *, model_s: float | None = None,
                        key: Mapping[str, Any] | None = None) -> None:
        """Write a prediction atomically as float32 ``.npy``, its ``key`` and model time in a ``.json`` beside it.

        Order: the old sidecar is removed, the ``.npy`` written, then the sidecar. A prediction is used only
        with a sidecar whose key matches, so a write cut off anywhere leaves a prediction without a sidecar
        (computed again), never a new sidecar beside an old prediction or the reverse.
        """
        array = np.ascontiguousarray(disparity, dtype=np.float32)
        if array.ndim != 2:
            raise ValueError(f"prediction for {path.name} has shape {array.shape}, expected (H, W)")
        self.ensure_manifest()
        sidecar = path.with_suffix(".json")
        sidecar.unlink(missing_ok=True)
        with atomic_path(path) as temp:
            with open(temp, "wb") as handle:
                np.save(handle, array, allow_pickle=False)
        atomic_write_json(sidecar, jsonable({"model_s": None if model_s is None else float(model_s), "key": key}))

    # -------------------------------------------------------------------------------------- statistics

    def stats_path(self, entry: str, sample_id: str, iterations: int | None) -> Path:
        return self.root / "stats" / entry / _iters_dir(iterations) / f"{sample_filename(sample_id)}.json"

    def cached_stats(self, entry: str, sample_id: str, iterations: int | None,
                     key: Mapping[str, Any] | None) -> tuple[dict[str, Any] | None, str | None]:
        """``(record, problem)``: the cached statistics record (``ImageStats.to_dict()`` form under
        ``"stats"``) when its key matches ``key`` (``None``: no key check), else why not (``None`` if absent)."""
        path = self.stats_path(entry, sample_id, iterations)
        if not path.is_file():
            return None, None
        record = _read_json(path)  # decoding the statistics is the caller's (the runner's) part
        if not isinstance(record, dict) or not isinstance(record.get("stats"), dict) or record.get("sample") != sample_id:
            return None, DAMAGED
        problem = None if key is None else key_problem(record.get("key"), key)
        return (None, problem) if problem is not None else (record, None)

    def load_stats(self, entry: str, sample_id: str, iterations: int | None) -> dict[str, Any] | None:
        """Cached per-image statistics record without a key check, or ``None``; damage is an error."""
        record, problem = self.cached_stats(entry, sample_id, iterations, None)
        if problem is not None:
            raise StoreMismatchError(f"{self.stats_path(entry, sample_id, iterations)}: {problem}; "
                                     f"`ggev-eval cache verify --repair` drops it")
        return record

    def save_stats(self, entry: str, sample_id: str, iterations: int | None, stats: Mapping[str, Any],
                   extra: Mapping[str, Any] | None = None, key: Mapping[str, Any] | None = None) -> None:
        """Write one sample's statistics and their ``key`` atomically (after its prediction), as compact JSON
        (one item per sample: unindented it costs a quarter of the time to write)."""
        self.ensure_manifest()
        record = {"sample": sample_id, "stats": stats, **(extra or {}), "key": key}
        atomic_write_json(self.stats_path(entry, sample_id, iterations), jsonable(record), allow_nan=True,
                          indent=None, separators=(",", ":"))


# ------------------------------------------------------------------------------------ reading items


def _read_array(path: Path) -> np.ndarray | str:
    """A cached prediction array, or a problem in words."""
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as error:
        return f"{DAMAGED} (unreadable .npy: {error})"
    if not isinstance(array, np.ndarray) or array.dtype != np.float32 or array.ndim != 2:
        return f"{DAMAGED} (cached prediction is {getattr(array, 'dtype', '?')} {getattr(array, 'shape', '?')}, " \
               f"expected float32 (H, W))"
    return array


def _stats_problem(record: Any) -> str | None:
    """Why a statistics record cannot be used as one (``None``: it decodes)."""
    from ggev_eval.metrics.stats import ImageStats

    if not isinstance(record, dict) or not isinstance(record.get("stats"), dict) or "sample" not in record:
        return DAMAGED
    try:
        ImageStats.from_dict(record["stats"])
    except (KeyError, TypeError, ValueError, AttributeError):
        return DAMAGED
    return None


def item_problem(path: Path, root: Path) -> str | None:
    """Re-read one cached file of the layout and say what is wrong with it (``None``: it reads back whole)."""
    parts = path.relative_to(root).parts
    if _TEMP.match(parts[-1]):
        return "leftover temporary file"
    if parts == ("manifest.json",):
        record = _read_json(path)
        return None if isinstance(record, dict) and record.get("schema") else "damaged manifest"
    if parts[0] == "predictions" and path.suffix == ".npy":
        problem = _read_array(path)
        if isinstance(problem, str):
            return problem
        return None if path.with_suffix(".json").is_file() else "prediction without its sidecar (a cut-off write)"
    record = _read_json(path)
    if parts[0] == "stats":
        return _stats_problem(record)
    if not isinstance(record, dict) or not isinstance(record.get("model_s"), (int, float, type(None))):
        return DAMAGED
    if parts[0] == "predictions" and not path.with_suffix(".npy").is_file():
        return "sidecar without its prediction"
    return None
