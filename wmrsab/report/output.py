"""Writing one run to a folder: indices.json, series.csv, figures."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from pathlib import Path

from wmrsab.result import INDEX_NAMES, Result
from wmrsab.run_folder import write_files

INDEX_KEYS = INDEX_NAMES


def index_cell(v: float | None) -> str:
    """An index in a table: '–' where it is not defined or the run diverged."""
    return "–" if v is None or not math.isfinite(v) else f"{v:.6g}"


def index_table(rows: Mapping[str, Mapping[str, float | None]], label: str = "run") -> str:
    """A markdown table of e1-e4, one row per named run."""
    lines = [f"| {label} | e1 | e2 | e3 | e4 |", "|---|---|---|---|---|"]
    lines += [
        f"| {name} | " + " | ".join(index_cell(idx.get(k)) for k in INDEX_KEYS) + " |" for name, idx in rows.items()
    ]
    return "\n".join(lines)


def write_run(r: Result, out: Path, figures: bool = True) -> list[Path]:
    """Everything about one run; the series are written even when the run diverged."""
    from wmrsab import figures as drawing

    files = write_files(r, out)
    if figures and len(r.t) == 0:
        warnings.warn(f"figures skipped for {out}: the run has no sample (it diverged at its first update)",
                      RuntimeWarning, stacklevel=2)  # fmt: skip
    elif figures:
        try:
            files += drawing.figures(r, out)
        except (ValueError, OverflowError, FloatingPointError) as exc:  # e.g. values beyond what a plot can draw
            warnings.warn(f"figures skipped for {out}: {exc}", RuntimeWarning, stacklevel=2)
    return files
