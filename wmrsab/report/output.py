"""Writing one run to a folder: indices.json, series.csv, figures."""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from wmrsab.result import INDEX_NAMES, Result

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


def write_series(r: Result, path: Path) -> Path:
    return write_columns(r.to_columns(), path)


def write_columns(cols: dict[str, np.ndarray], path: Path) -> Path:
    """Named equal-length series as one CSV with a header row, and beside it columns.json: the unit
    and meaning of each column (from generated/model.json)."""
    np.savetxt(
        path, np.column_stack(list(cols.values())), delimiter=",", header=",".join(cols), comments="", fmt="%.10g"
    )
    (path.parent / "columns.json").write_text(json.dumps(column_docs(list(cols)), indent=1) + "\n")
    return path


def column_docs(names: list[str]) -> dict[str, dict[str, str]]:
    """Unit and meaning of each series name, as declared in derive/series.py."""
    from wmrsab._runtime.generated import model_json
    from wmrsab.errors import StaleGeneratedCode

    docs = model_json().get("series", {})
    missing = [n for n in names if n not in docs]
    if missing:
        raise StaleGeneratedCode(
            f"generated/model.json documents no series {', '.join(missing)} (run python -m derive)"
        )
    return {n: docs[n] for n in names}


def run_summary(r: Result) -> dict:
    """indices.json of one run of either plant (what `Result.load` reads back)."""
    indices = {k: (None if not np.isfinite(v) else v) for k, v in r.indices.items()}
    diverged = {"t_diverged": r.extra["t_diverged"]} if "t_diverged" in r.extra else {}
    if r.engine == "mujoco":
        return {
            "plant": "mujoco", "status": r.status, "message": r.message, "initial_q": list(r.scenario.initial.q),
            "indices": indices, "control_period": r.extra["control_period"],
            "max_slip_ratio": r.extra["max_slip_ratio"], **diverged, "actuators": r.actuators(),
            "mujoco": r.extra["mujoco"], "dense": r.extra.get("dense", {}),
        }  # fmt: skip
    from wmrsab.reference import feasibility

    return {
        "status": r.status,
        "reference": {"shape": r.scenario.reference.shape, "feasibility": feasibility(r.scenario, r.reference)},
        "message": r.message,
        "engine": r.engine,
        "variant": r.scenario.simulation.variant,
        "initial_q": list(r.scenario.initial.q),
        "indices": indices,
        **diverged,
        "diagnostics": r.diagnostics(),
        "dense": r.extra.get("dense", {}),  # the peaks at every integrator step (Result.actuators)
    }


def write_run(r: Result, out: Path, figures: bool = True) -> list[Path]:
    """Everything about one run; the series are written even when the run diverged."""
    from wmrsab.report import plots

    out.mkdir(parents=True, exist_ok=True)
    files = [write_series(r, out / "series.csv")]
    (out / "indices.json").write_text(json.dumps(run_summary(r), indent=1) + "\n")
    (out / "scenario.json").write_text(json.dumps(r.scenario.to_dict(), indent=1) + "\n")
    files += [out / "indices.json", out / "scenario.json"]
    if figures and len(r.t) == 0:
        warnings.warn(f"figures skipped for {out}: the run has no sample (it diverged at its first update)",
                      RuntimeWarning, stacklevel=2)  # fmt: skip
    elif figures:
        try:
            files += plots.figures(r, out)
        except (ValueError, OverflowError, FloatingPointError) as exc:  # e.g. values beyond what a plot can draw
            warnings.warn(f"figures skipped for {out}: {exc}", RuntimeWarning, stacklevel=2)
    return files
