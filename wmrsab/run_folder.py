"""A run folder, written and read back: what `Result.save(DIR)` and `wmrsab simulate` write, and
`Result.load(DIR)` and `wmrsab plot DIR` build a Result from.

A run folder (either plant) holds series.csv (with columns.json: each column's unit), indices.json
and scenario.json; the Result rebuilt from them has the same series, indices, status and scenario,
and redraws the same figures.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from wmrsab.errors import ScenarioError, WmrsabError

if TYPE_CHECKING:
    from wmrsab.result import Result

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


def write_files(r: Result, out: Path) -> list[Path]:
    """series.csv (and columns.json), indices.json and scenario.json of one run into out (created),
    written even when the run diverged."""
    out.mkdir(parents=True, exist_ok=True)
    files = [write_series(r, out / "series.csv")]
    (out / "indices.json").write_text(json.dumps(run_summary(r), indent=1) + "\n")
    (out / "scenario.json").write_text(json.dumps(r.scenario.to_dict(), indent=1) + "\n")
    return [*files, out / "indices.json", out / "scenario.json"]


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
