"""Writing one run to a folder: indices.json, series.csv, figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from wmrsab.simulate import Result


def write_series(r: Result, path: Path) -> Path:
    cols = r.to_columns()
    np.savetxt(
        path, np.column_stack(list(cols.values())), delimiter=",", header=",".join(cols), comments="", fmt="%.10g"
    )
    return path


def run_summary(r: Result) -> dict:
    return {
        "status": r.status,
        "message": r.message,
        "engine": r.engine,
        "variant": r.scenario.simulation.variant,
        "initial_q": list(r.scenario.initial.q),
        "indices": {k: (None if not np.isfinite(v) else v) for k, v in r.indices.items()},
        "diagnostics": r.diagnostics(),
    }


def write_run(r: Result, out: Path, figures: bool = True) -> list[Path]:
    """Everything about one run; the series are written even when the run diverged."""
    from wmrsab import plots

    out.mkdir(parents=True, exist_ok=True)
    files = [write_series(r, out / "series.csv")]
    (out / "indices.json").write_text(json.dumps(run_summary(r), indent=1) + "\n")
    (out / "scenario.json").write_text(json.dumps(r.scenario.to_dict(), indent=1) + "\n")
    files += [out / "indices.json", out / "scenario.json"]
    if figures:
        files += plots.figures(r, out)
    return files
