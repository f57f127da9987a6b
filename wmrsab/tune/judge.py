"""A candidate's case rows -> its objective(s), constraint violations and status.

Per case the row of `wmrsab.sweep.run.run_row`. A case that never settles counts its horizon T
as settling time; a diverged case makes the whole candidate 'diverged' (its objective undefined).
Constraint values follow Optuna's convention: <= 0 is satisfied, > 0 is the violation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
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
    dropped: tuple[int, ...] = ()  # the plant draws left out under on_draws < 1
    # what the sampler is told (its penalty, TPE's constraints): settled_by as one value, a case
    # never settled counted as settling at T + 1 s; the reported violations split it (unsettled)
    sampler_violations: dict[str, float] = field(default_factory=dict)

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
    """rows: one per case, in case order. The objectives and constraints are judged on the counted
    cases: every case, or under [constraints] on_draws < 1 the base plant's cases and those of the
    plant draws that meet the constraints best (`counted`)."""
    per_case = [_case_violations(spec, r, c) for r, c in zip(rows, spec.cases)]
    told_case = [_sampler_case(spec, r, c, v) for r, c, v in zip(rows, spec.cases, per_case)]
    counted, dropped = _counted(spec, told_case)
    cases = [{k: r.get(k, math.nan) for k in CASE_METRICS} for r in rows]
    diverged = sum(rows[i]["status"] != "ok" for i in counted)
    objectives = []
    for name in spec.minimize:
        vals = np.array([_metric(rows[i], name, spec.cases[i].scenario.simulation.T) for i in counted])
        objectives.append(aggregate(vals, spec.aggregate, spec.level) if not diverged else math.nan)
    violations = _aggregate(spec.constraints.names(), per_case, counted)
    told = _aggregate([n for n in spec.constraints.names() if n != "unsettled"], told_case, counted)
    if diverged:
        status = "diverged"
    elif any(v > 0 for v in violations.values()):
        status = "infeasible"
    else:
        status = "ok"
    return Verdict(tuple(objectives), violations, status, cases, dropped, told)


def _aggregate(names, per_case: list[dict[str, float | None]], counted: list[int]) -> dict[str, float]:
    """Each constraint over the counted cases: a count of cases summed, the others the worst excess."""
    out: dict[str, float] = {}
    for name in names:
        values = [v for i in counted if (v := per_case[i][name]) is not None]
        counts = name in ("diverged", "unsettled")
        out[name] = float(sum(values)) if counts else max(values, default=0.0)
    return out


def _sampler_case(spec: TuneSpec, r: dict[str, Any], c: Any, reported: dict[str, float | None]) -> dict:
    """One case's constraint values as the sampler is told them: settled_by in one value, a case that
    never settles as settling at T + 1 s (the penalty's landscape: the unsettled count, 100 times
    steeper, left CMA-ES with one feasible trial of 300 in the report's tune, against six)."""
    told = {k: v for k, v in reported.items() if k != "unsettled"}
    if spec.constraints.settled_by is not None:
        t = float(r["settling_time"])
        told["settled_by"] = (t if math.isfinite(t) else c.scenario.simulation.T + 1.0) - spec.constraints.settled_by
    return told


def _case_violations(spec: TuneSpec, r: dict[str, Any], c: Any) -> dict[str, float | None]:
    """Each constraint's value on one case (<= 0 met; None: not judged there)."""
    con = spec.constraints
    ok = r["status"] == "ok"
    out: dict[str, float | None] = {}
    if con.peak_abs_U is not None:
        limit = (c.scenario.motor.U_max if con.peak_abs_U == "U_max" else float(con.peak_abs_U)) - con.margin
        peak = float(r["peak_abs_U"])  # at every integrator step (or controller update), not the samples
        out["peak_abs_U"] = peak - limit if math.isfinite(peak) and ok else DIVERGED_VALUE
    if con.mu_required is not None:
        mu = c.scenario.ground.mu if con.mu_required == "mu" else float(con.mu_required)
        out["mu_required"] = _traction_excess(r, "peak_mu_required", mu)
    if con.time_above_mu is not None:
        out["time_above_mu"] = _traction_excess(r, "time_above_mu", con.time_above_mu)
    if not con.diverged:
        out["diverged"] = float(not ok)
    if con.settled_by is not None:
        t = float(r["settling_time"])
        # seconds late where the case settles; one that never settles (or diverges) is counted apart
        out["settled_by"] = t - con.settled_by if math.isfinite(t) and ok else None
        out["unsettled"] = float(not (math.isfinite(t) and ok))
    if con.period_margin is not None:  # the local period bound (wmrsab.analysis) in control periods
        out["period_margin"] = con.period_margin - float(r.get("period_ratio", 0.0))
    if con.delay_margin is not None:  # whole periods; -1 in the row: unstable without delay
        out["delay_margin"] = float(con.delay_margin - r.get("delay_margin", -1.0))
    return out


def _counted(spec: TuneSpec, per_case: list[dict[str, float | None]]) -> tuple[list[int], tuple[int, ...]]:
    """The cases judged, and the plant draws left out: with on_draws = 1 every case; else the
    cases of the base plant and of the ceil(on_draws n) draws (of n) whose constraints are met best,
    ranked by the sum of their cases' violations, each relative to its constraint's scale."""
    draws = spec.plant_draws()
    if spec.constraints.on_draws >= 1 or not draws:
        return list(range(len(spec.cases))), ()

    def badness(d: int) -> float:
        return sum(
            max(v, 0.0) / violation_scale(spec, name)
            for i, c in enumerate(spec.cases)
            if c.draw == d
            for name, v in per_case[i].items()
            if v is not None
        )

    keep = spec.draws_kept()
    ranked = sorted(draws, key=lambda d: (badness(d), d))
    kept = set(ranked[:keep])
    counted = [i for i, c in enumerate(spec.cases) if c.draw is None or c.draw in kept]
    return counted, tuple(sorted(ranked[keep:]))


def violation_scale(spec: TuneSpec, name: str) -> float:
    """What a violation is measured against: the limit itself (1 % over a 40 V limit is 0.01)."""
    con, base = spec.constraints, spec.base
    if name == "peak_abs_U":
        return base.motor.U_max if con.peak_abs_U == "U_max" else float(con.peak_abs_U)  # type: ignore[arg-type]
    if name == "mu_required":
        return base.ground.mu if con.mu_required == "mu" else float(con.mu_required)  # type: ignore[arg-type]
    if name == "settled_by":
        return base.simulation.T
    if name == "time_above_mu":
        return max(float(con.time_above_mu or 0.0), 0.1)  # s
    if name == "period_margin":
        return float(con.period_margin or 1.0)
    if name == "delay_margin":
        return max(1.0, float(con.delay_margin or 0))
    return 1.0  # diverged, unsettled: a count of cases


def _traction_excess(r: dict[str, Any], key: str, limit: float) -> float | None:
    """r[key] - limit (DIVERGED_VALUE for a failed or missing value). A MuJoCo row has no no-slip
    model to judge: its 3D contacts slip instead, which shows in its tracking; it is not judged
    (None)."""
    if r.get("plant") == "mujoco" and r["status"] == "ok":
        return None
    value = float(r.get(key, math.nan))
    return value - limit if math.isfinite(value) and r["status"] == "ok" else DIVERGED_VALUE


# an objective's words and unit, on an axis or a table's head (e3 and e4 sum the task errors of
# both channels, m and rad, as the paper prints them)
OBJECTIVE_WORDS = {
    "e1": "e1 (77), m²", "e2": "e2 (78), rad²", "e3": "e3 (79), m² + rad²", "e4": "e4 (80), (m² + rad²)/s²",
    "settling_time": "settling time, s", "control_energy": "control energy, V² s", "peak_abs_U": "peak |U|, V",
}  # fmt: skip


def objective_words(name: str) -> str:
    """'mean_e1' -> 'mean e1 (77), m²'."""
    how, _, metric = name.partition("_")
    return f"{how} {OBJECTIVE_WORDS.get(metric, metric)}"


def objective_names(spec: TuneSpec) -> tuple[str, ...]:
    return tuple(f"{spec.aggregate}_{m}" for m in spec.minimize)
