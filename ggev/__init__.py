"""GGEV stereo network in pure PyTorch (loads the official checkpoints unchanged).

>>> import ggev
>>> model = ggev.load("sceneflow.pth")                        # doctest: +SKIP
>>> disparity = ggev.predict(model, left, right, iters=8)      # doctest: +SKIP

The names below are imported on first use (PEP 562), so ``import ggev.heap`` or ``ggev.padding``
alone does not import torch and the network: ``ggev_eval``'s worker processes use :mod:`ggev.heap`
without them. A submodule is also reachable as an attribute (``ggev.deploy``) once ``ggev`` is imported.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: Public name -> the submodule that defines it.
_EXPORTS = {
    "CheckpointError": "checkpoint",
    "CheckpointMismatchError": "checkpoint",
    "detect_encoder": "checkpoint",
    "load": "checkpoint",
    "read_state_dict": "checkpoint",
    "GGEVConfig": "config",
    "predict": "inference",
    "predict_iterations": "inference",
    "GGEV": "model",
    "GGEVOutput": "model",
    "Padding": "padding",
    "pad_to_multiple": "padding",
    "padding_for": "padding",
    "unpad": "padding",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from ggev.checkpoint import CheckpointError, CheckpointMismatchError, detect_encoder, load, read_state_dict
    from ggev.config import GGEVConfig
    from ggev.inference import predict, predict_iterations
    from ggev.model import GGEV, GGEVOutput
    from ggev.padding import Padding, pad_to_multiple, padding_for, unpad


def __getattr__(name: str) -> Any:
    """Import an exported name's submodule, or a submodule itself, on first access."""
    module = _EXPORTS.get(name)
    if module is not None:
        value = getattr(importlib.import_module(f"ggev.{module}"), name)
        globals()[name] = value
        return value
    if not name.startswith("_"):
        try:
            return importlib.import_module(f"ggev.{name}")
        except ModuleNotFoundError as error:
            if error.name != f"ggev.{name}":
                raise
    raise AttributeError(f"module 'ggev' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
