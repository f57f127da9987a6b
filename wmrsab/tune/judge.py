"""A candidate's case rows -> its objective(s), constraint violations and status.

Per case the row of `wmrsab.sweep.run.run_row`. A case that never settles counts its horizon T
as settling time; a diverged case makes the whole candidate 'diverged' (its objective undefined).
Constraint values follow Optuna's convention: <= 0 is satisfied, > 0 is the violation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from wmrsab.tune.spec import TuneSpec

# what the optimiser is told for a diverged candidate: worse than any finite objective it can
# meet, finite so that every sampler ranks it (the tables keep NaN)
DIVERGED_VALUE = 1e9
CASE_METRICS = (
    "e1", "e2", "e3", "e4", "peak_abs_U", "peak_mu_required", "time_above_mu", "settling_time", "control_energy",
    "status",
)  # fmt: skip


@dataclass(frozen=True)
class Verdict:
    objectives: tuple[float, ...]  # NaN when a case diverged
    violations: dict[str, float]  # constraint name -> value (<= 0 satisfied)
    status: str  # ok | infeasible | diverged
    cases: list[dict[str, Any]]  # per case: CASE_METRICS

    @property
    def told(self) -> tuple[float, ...]:
        return tuple(v if math.isfinite(v) else DIVERGED_VALUE for v in self.objectives)

    @property
    def feasible(self) -> bool:
        return self.status == "ok"


def aggregate(values: np.ndarray, how: str, level: float) -> float:
    if how == "mean":
        return float(np.mean(values))
    if how == "max":
        return float(np.max(values))
    k = max(1, math.ceil((1 - level) * len(values)))  # cvar: the mean of the worst k cases
    return float(np.mean(np.sort(values)[-k:]))


def _metric(row: dict[str, Any], name: str, horizon: float) -> float:
    v = float(row[name])
    if name == "settling_time" and not math.isfinite(v) and row["status"] == "ok":
        return horizon  # never settled: the whole horizon
    return v


def judge(spec: TuneSpec, rows: list[dict[str, Any]]) -> Verdict:
    """rows: one per case, in case order."""
    cases = [{k: r.get(k, math.nan) for k in CASE_METRICS} for r in rows]
    diverged = sum(r["status"] != "ok" for r in rows)
    objectives = []
    for name in spec.minimize:
        vals = np.array([_metric(r, name, c.scenario.simulation.T) for r, c in zip(rows, spec.cases)])
        objectives.append(aggregate(vals, spec.aggregate, spec.level) if not diverged else math.nan)
    con = spec.constraints
    violations: dict[str, float] = {}
    if con.peak_abs_U is not None:
        over = []
        for r, c in zip(rows, spec.cases):
            limit = (c.scenario.motor.U_max if con.peak_abs_U == "U_max" else float(con.peak_abs_U)) - con.margin
            peak = float(r["peak_abs_U"])  # at every integrator step (or controller update), not the samples
            over.append(peak - limit if math.isfinite(peak) and r["status"] == "ok" else DIVERGED_VALUE)
        violations["peak_abs_U"] = max(over)
    if con.mu_required is not None:
        violations["mu_required"] = _traction_excess(
            rows, spec, "peak_mu_required",
            lambda c: c.scenario.ground.mu if con.mu_required == "mu" else float(con.mu_required),
        )  # fmt: skip
    if con.time_above_mu is not None:
        violations["time_above_mu"] = _traction_excess(rows, spec, "time_above_mu", lambda c: con.time_above_mu)
    if not con.diverged:
        violations["diverged"] = float(diverged)
    if con.settled_by is not None:
        late = []
        for r, c in zip(rows, spec.cases):
            t = float(r["settling_time"])
            late.append((t if math.isfinite(t) else c.scenario.simulation.T + 1.0) - con.settled_by)
        violations["settled_by"] = max(late)
    if diverged:
        status = "diverged"
    elif any(v > 0 for v in violations.values()):
        status = "infeasible"
    else:
        status = "ok"
    return Verdict(tuple(objectives), violations, status, cases)


def _traction_excess(rows: list[dict[str, Any]], spec: TuneSpec, key: str, limit_of) -> float:
    """The largest row[key] - limit_of(case) over the cases (DIVERGED_VALUE for a failed or missing
    one). A MuJoCo row has no no-slip model to judge: its 3D contacts slip instead, which shows in
    its tracking; it is left out (0 when every row is)."""
    over = []
    for r, c in zip(rows, spec.cases):
        if r.get("plant") == "mujoco" and r["status"] == "ok":
            continue
        value = float(r.get(key, math.nan))
        over.append(value - limit_of(c) if math.isfinite(value) and r["status"] == "ok" else DIVERGED_VALUE)
    return max(over, default=0.0)


def objective_names(spec: TuneSpec) -> tuple[str, ...]:
    return tuple(f"{spec.aggregate}_{m}" for m in spec.minimize)
