"""A run folder, written and read back: what `Result.save(DIR)` and `wmrsab simulate` write, and
`Result.load(DIR)` and `wmrsab plot DIR` build a Result from.

A run folder (either plant) holds series.csv (with columns.json: each column's unit), indices.json
and scenario.json; the Result rebuilt from them has the same series, indices, status and scenario,
and redraws the same figures.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from wmrsab.errors import DamagedFile, ScenarioError
from wmrsab.readback import NUMBER_OR_NULL, Shape, read_json, read_series

if TYPE_CHECKING:
    from wmrsab.result import Result

NEEDED = ("series.csv", "indices.json", "scenario.json")
STATUSES = ("ok", "diverged")  # wmrsab.result.Status values
_NUMBERS = {"type": "object", "additionalProperties": NUMBER_OR_NULL}
INDICES = Shape(
    {
        "type": "object",
        "properties": {
            "status": {"enum": list(STATUSES)}, "message": {"type": "string"}, "plant": {"enum": ["mujoco"]},
            "engine": {"type": "string"}, "indices": _NUMBERS, "dense": _NUMBERS, "t_diverged": NUMBER_OR_NULL,
            "control_period": {"type": "number", "exclusiveMinimum": 0}, "max_slip_ratio": NUMBER_OR_NULL,
            "initial_q": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
        },
        "required": ["status", "indices"],
    },
    "write the run again (wmrsab simulate --out DIR)",
)  # fmt: skip
SCENARIO = Shape({"type": "object"}, "write the run again (wmrsab simulate --out DIR)")


def read_run(folder: str | Path) -> dict[str, Any]:
    """The pieces of a Result from a run folder written by `wmrsab simulate` or `write_run`: the
    keyword arguments of Result (status as its string)."""
    from wmrsab._runtime.generated import load_model
    from wmrsab.reference import build
    from wmrsab.scenario import Scenario, with_changes

    folder = Path(folder)
    missing = [name for name in NEEDED if not (folder / name).is_file()]
    if missing:
        raise DamagedFile(f"{folder}: not a run folder (no {', '.join(missing)})")
    summary = read_json(folder / "indices.json", INDICES)
    status = summary["status"]
    changes = read_json(folder / "scenario.json", SCENARIO)
    try:
        sc = with_changes(Scenario(), changes, origin=str(folder / "scenario.json"))
    except ScenarioError as exc:
        raise DamagedFile(f"{exc}; write the run again (wmrsab simulate --out DIR)") from None
    t, columns = read_series(folder / "series.csv")
    T, end = sc.simulation.T, float(t[-1])
    if abs(t[0]) > 1e-9 * T or end > T * (1 + 1e-9) or (status == "ok" and end < T * (1 - 1e-9)):
        span = "[0, T]" if status == "ok" else "[0, T] or less"
        raise DamagedFile(
            f"{folder / 'series.csv'}: damaged, its t spans [{t[0]:g}, {end:g}] s, a run that "
            f"{'ended' if status == 'ok' else 'diverged'} spans {span} (T = {T:g} s in scenario.json): rows cut away?"
        )
    try:
        ref = build(sc)
    except ScenarioError:
        ref = None  # e.g. a path file since moved: the series still hold the reference robot
    indices = {k: (math.nan if v is None else float(v)) for k, v in summary["indices"].items()}
    mujoco = summary.get("plant") == "mujoco"
    state = () if mujoco else tuple(n for n in load_model().state if n in columns)
    extra = {k: summary[k] for k in ("control_period", "max_slip_ratio", "t_diverged") if k in summary}
    if summary.get("dense"):
        extra["dense"] = {k: math.nan if v is None else float(v) for k, v in summary["dense"].items()}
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
        "reference": {
            "shape": r.scenario.reference.shape,
            "feasibility": r.plan.feasibility if r.plan is not None else feasibility(r.scenario, r.reference),
        },
        "message": r.message,
        "engine": r.engine,
        "variant": r.scenario.simulation.variant,
        "initial_q": list(r.scenario.initial.q),
        "indices": indices,
        **diverged,
        "diagnostics": r.diagnostics(),
        "dense": r.extra.get("dense", {}),  # the peaks at every integrator step (Result.actuators)
    }
