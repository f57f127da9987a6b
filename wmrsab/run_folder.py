"""A run folder read back: what `Result.load(DIR)` and `wmrsab plot DIR` build a Result from.

A folder written by `wmrsab simulate` (either plant) holds series.csv, indices.json and
scenario.json; the Result rebuilt from them has the same series, indices, status and scenario, and
redraws the same figures.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab.errors import ScenarioError, WmrsabError

NEEDED = ("series.csv", "indices.json", "scenario.json")
STATUSES = ("ok", "diverged")  # wmrsab.result.Status values


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise WmrsabError(f"{path}: unreadable ({exc})") from None


def _series(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    try:
        with path.open(newline="") as fh:
            header = next(csv.reader(fh))
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, StopIteration, ValueError, UnicodeDecodeError) as exc:
        raise WmrsabError(f"{path}: unreadable as a series file ({exc or 'empty'})") from None
    if data.shape[1] != len(header) or header[0] != "t":
        raise WmrsabError(
            f"{path}: the header names {len(header)} columns starting with t, the rows have {data.shape[1]}"
        )
    t = data[:, 0]
    if len(t) == 0 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        bad = int(np.argmax(np.diff(t) <= 0)) + 2 if len(t) > 1 and np.any(np.diff(t) <= 0) else None
        raise WmrsabError(
            f"{path}: t must be finite and increasing from row to row"
            + (f" (row {bad} does not come after the one before it: rows appended?)" if bad else "")
        )
    return t, {name: data[:, k] for k, name in enumerate(header) if k}


def read_run(folder: str | Path) -> dict[str, Any]:
    """The pieces of a Result from a run folder written by `wmrsab simulate` or `write_run`: the
    keyword arguments of Result (status as its string)."""
    from wmrsab._runtime.generated import load_model
    from wmrsab.reference import build
    from wmrsab.scenario import Scenario, with_changes

    folder = Path(folder)
    missing = [name for name in NEEDED if not (folder / name).is_file()]
    if missing:
        raise WmrsabError(f"{folder}: not a run folder (no {', '.join(missing)})")
    summary = _json(folder / "indices.json")
    if not isinstance(summary, dict):
        raise WmrsabError(f"{folder / 'indices.json'}: expected a JSON object, got {type(summary).__name__}")
    status = summary.get("status", "ok")
    if status not in STATUSES:
        raise WmrsabError(f"{folder / 'indices.json'}: status must be one of {', '.join(STATUSES)}, got {status!r}")
    try:
        sc = with_changes(Scenario(), _json(folder / "scenario.json"), origin=str(folder / "scenario.json"))
    except ScenarioError as exc:
        raise WmrsabError(str(exc)) from None
    t, columns = _series(folder / "series.csv")
    try:
        ref = build(sc)
    except ScenarioError:
        ref = None  # e.g. a path file since moved: the series still hold the reference robot
    indices = {k: (math.nan if v is None else float(v)) for k, v in summary.get("indices", {}).items()}
    mujoco = summary.get("plant") == "mujoco"
    state = () if mujoco else tuple(n for n in load_model().state if n in columns)
    extra = {k: summary[k] for k in ("control_period", "max_slip_ratio", "t_diverged") if k in summary}
    dense = summary.get("dense")
    if isinstance(dense, dict) and all(isinstance(v, (int, float)) for v in dense.values()):
        extra["dense"] = {k: float(v) for k, v in dense.items()}  # else the peaks come from the samples
    return {
        "scenario": sc, "t": t, "columns": columns, "status": status,
        "message": summary.get("message", ""), "indices": indices,
        "plant": "MuJoCo" if mujoco else f"analytic ({sc.simulation.variant})",
        "engine": "mujoco" if mujoco else summary.get("engine", ""), "reference": ref, "extra": extra,
        "state_names": state,
    }  # fmt: skip
