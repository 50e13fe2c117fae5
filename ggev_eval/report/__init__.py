"""Reports built from results files: the paper's published numbers as data and paper-layout tables."""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "PaperColumn", "PaperRow", "PaperTable", "load_paper_table", "paper_dir",
    "Table", "format_value", "metric_header", "render", "summary_table", "zero_shot_table",
]

#: Where each exported name lives; imported on first use (PEP 562), so importing ``ggev_eval.report.tables``
#: for an eval's summary does not import ``report.paper`` (tomllib and the paper's data classes) as well.
_HOME = {**dict.fromkeys(("PaperColumn", "PaperRow", "PaperTable", "load_paper_table", "paper_dir"), "paper"),
         **dict.fromkeys(("Table", "format_value", "metric_header", "render", "summary_table", "zero_shot_table"),
                         "tables")}


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    globals()[name] = value
    return value
