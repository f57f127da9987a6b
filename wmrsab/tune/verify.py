"""Trust the result: every candidate that would be reported is run again one refinement finer
(rtol and atol / 10 and h_max / 2, or the fixed steps halved) and with saturation on. One whose
objective moves by more than 1 % or which then breaks a constraint is flagged and never reported
as best: the optimiser must not be rewarded for integration error. With [tune] mujoco, one that
passes is run on every case on the MuJoCo plant too, and refused when a case diverges there,
breaks a constraint (its peaks at every update and step) or moves the objective by more than
MUJOCO_TOLERANCE: gains that hold only on the no-slip model are not reported. With [tune] period,
one that passes the refined re-run is first run on every case with the controller sampled at that
period (derive/sampled.py: what a robot runs) and refused the same way (SAMPLED_TOLERANCE)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from wmrsab.simulate import refined
from wmrsab.tune.judge import Verdict
from wmrsab.tune.spec import TuneSpec
from wmrsab.tune.study import Candidate, evaluate, verdict_of

TOLERANCE = 0.01  # largest relative move of an objective under refinement
MAX_CHECKED = 12  # candidates re-run at most (single objective: best first until one passes)
MUJOCO_TOLERANCE = 0.10  # largest relative difference of an objective on the MuJoCo plant
MAX_MUJOCO = 3  # candidates run on the MuJoCo plant at most (every case takes seconds there)
SAMPLED_TOLERANCE = 0.05  # largest relative move of an objective under the sampled controller


@dataclass(frozen=True)
class Check:
    number: int
    params: dict[str, Any] | None
    objectives: tuple[float, ...]
    refined: Verdict
    change: tuple[float, ...]  # relative change of each objective
    mujoco: Verdict | None = None  # every case on the MuJoCo plant (None: not run)
    mujoco_owed: bool = False  # it should have run there, but the MuJoCo budget was spent: not passed
    sampled: Verdict | None = None  # every case with the controller sampled at [tune] period (None: not run)

    def _moved(self, leg: Verdict | None) -> tuple[float, ...]:
        """Relative change of each objective on a verification leg (empty when it did not run)."""
        return () if leg is None else tuple(_change(a, b) for a, b in zip(self.objectives, leg.objectives))

    def _holds(self, leg: Verdict | None, tolerance: float) -> bool:
        return leg is None or (leg.feasible and all(c <= tolerance for c in self._moved(leg)))

    @property
    def sampled_change(self) -> tuple[float, ...]:
        return self._moved(self.sampled)

    @property
    def mujoco_change(self) -> tuple[float, ...]:
        return self._moved(self.mujoco)

    @property
    def passed(self) -> bool:
        refined = self.refined.feasible and all(c <= TOLERANCE for c in self.change)
        on_robot = self._holds(self.sampled, SAMPLED_TOLERANCE) and self._holds(self.mujoco, MUJOCO_TOLERANCE)
        return refined and on_robot and not self.mujoco_owed

    @property
    def reason(self) -> str:
        if self.passed:
            return "passed"
        why = [*_broken("refined run", self.refined)]
        moved = [f"{c:.2%}" for c in self.change if not c <= TOLERANCE]
        if moved:
            why.append(f"objective moved {', '.join(moved)} (> {TOLERANCE:.0%})")
        why += _broken("sampled controller", self.sampled)
        why += _off(self.sampled_change, SAMPLED_TOLERANCE, "under the sampled controller")
        why += _broken("MuJoCo plant", self.mujoco)
        if self.mujoco_owed:
            why.append(f"not run on the MuJoCo plant (at most {MAX_MUJOCO} candidates are)")
        why += _off(self.mujoco_change, MUJOCO_TOLERANCE, "on the MuJoCo plant")
        return "; ".join(why)


def _broken(leg: str, v: Verdict | None) -> list[str]:
    """'<leg> <status> (<the constraints it broke>)' when the leg ran and was infeasible."""
    if v is None or v.feasible:
        return []
    broken = [k for k, x in v.violations.items() if x > 0]
    return [f"{leg} {v.status} ({', '.join(broken) or 'diverged'})"]


def _off(changes: tuple[float, ...], tolerance: float, where: str) -> list[str]:
    off = [f"{c:.1%}" for c in changes if not c <= tolerance]
    return [f"objective {', '.join(off)} off {where} (> {tolerance:.0%})"] if off else []


def refined_spec(spec: TuneSpec) -> TuneSpec:
    return spec.with_cases(lambda sc: replace(sc, simulation=replace(refined(sc.simulation), saturation=True)))


def sampled_spec(spec: TuneSpec) -> TuneSpec:
    """Every case with the controller sampled at [tune] period (checked when the spec was read)."""
    from wmrsab.scenario import with_changes

    period = {"controller": {"period": spec.period}}
    return spec.with_cases(lambda sc: with_changes(sc, period))


def _change(a: float, b: float) -> float:
    if not (math.isfinite(a) and math.isfinite(b)):
        return math.inf
    return abs(b - a) / max(abs(a), 1e-12)


def check(
    spec: TuneSpec,
    cands: list[tuple[Candidate, tuple[float, ...]]],
    workers: int,
    scheduler: str | None,
    mujoco_limit: int = MAX_MUJOCO,
):
    """Re-run the candidates (with their coarse objectives) refined, and the first mujoco_limit that
    pass on the MuJoCo plant; one Check each, in their order."""
    fine = refined_spec(spec)
    objectives = {c.number: obj for c, obj in cands}
    out = {}
    for cand, verdict in evaluate(fine, [c for c, _ in cands], workers, scheduler):
        obj = objectives[cand.number]
        change = tuple(_change(a, b) for a, b in zip(obj, verdict.objectives))
        out[cand.number] = Check(cand.number, cand.params, obj, verdict, change)
    if spec.period > 0:
        passing = [c for c, _ in cands if out[c.number].passed]
        for cand, verdict in evaluate(sampled_spec(spec), passing, workers, scheduler):
            out[cand.number] = replace(out[cand.number], sampled=verdict)
    if spec.mujoco and mujoco_available():
        passing = [c for c, _ in cands if out[c.number].passed]
        good = passing[: max(mujoco_limit, 0)]
        for cand in passing[len(good) :]:
            out[cand.number] = replace(out[cand.number], mujoco_owed=True)
        for cand, verdict in evaluate(spec, good, workers, scheduler, mujoco=True):
            out[cand.number] = replace(out[cand.number], mujoco=verdict)
    return [out[c.number] for c, _ in cands]


def mujoco_available() -> bool:
    """Whether the MuJoCo plant can run (imported as the plant imports it: offscreen GL first)."""
    from wmrsab.mujoco.sim import MujocoUnavailable, _mujoco

    try:
        _mujoco()
    except MujocoUnavailable:
        return False
    return True


def pareto(points: list[tuple[int, tuple[float, ...]]]) -> list[int]:
    """The numbers of the non-dominated points (all objectives minimised), by first objective."""
    front = []
    for n, p in points:
        dominated = any(all(q_i <= p_i for q_i, p_i in zip(q, p)) and q != p for _, q in points)
        if not dominated:
            front.append((p, n))
    return [n for _, n in sorted(front)]


def within_drive(spec: TuneSpec, cases: list[dict[str, Any]]) -> bool:
    """Every case completed with its peak demanded |U| within that case's U_max: a front point a
    drive can follow, whether or not the spec constrains the voltage."""
    return len(cases) == len(spec.cases) and all(
        row["status"] == "ok" and float(row["peak_abs_U"]) <= case.scenario.motor.U_max
        for row, case in zip(cases, spec.cases)
    )


def _front_to_check(spec: TuneSpec, front: list[int], cases: dict[int, list]) -> list[int]:
    """At most MAX_CHECKED points evenly along the front, and always its best point within the
    drive's U_max (the one best.toml is to be), wherever it lies."""
    chosen = front
    if len(front) > MAX_CHECKED:
        step = (len(front) - 1) / (MAX_CHECKED - 1)
        chosen = [front[round(i * step)] for i in range(MAX_CHECKED)]
    inside = next((n for n in front if within_drive(spec, cases[n])), None)
    if inside is not None and inside not in chosen:
        chosen = sorted([*chosen, inside], key=front.index)
    return chosen


def select(spec: TuneSpec, trials: list, workers: int, scheduler: str | None) -> list[Check]:
    """The checks of the candidates a report would show: the best feasible trials in order until one
    passes (one objective), or the feasible Pareto front (two)."""
    feasible = [t for t in trials if verdict_of(t).get("status") == "ok"]
    objs = {t.number: tuple(verdict_of(t)["objectives"]) for t in feasible}
    params = {t.number: dict(t.params) for t in feasible}
    if len(spec.minimize) == 2:
        cases = {t.number: verdict_of(t).get("cases", []) for t in feasible}
        front = _front_to_check(spec, pareto(list(objs.items())), cases)
        return check(spec, [(Candidate(n, params[n]), objs[n]) for n in front], workers, scheduler)
    ranked = sorted(objs, key=lambda n: objs[n][0])[:MAX_CHECKED]
    checks: list[Check] = []
    step = 1  # one at a time: usually the first passes, and each runs every case on MuJoCo too
    for i in range(0, len(ranked), step):
        chunk = ranked[i : i + step]
        left = MAX_MUJOCO - sum(c.mujoco is not None for c in checks)
        checks += check(spec, [(Candidate(n, params[n]), objs[n]) for n in chunk], workers, scheduler, left)
        if any(c.passed for c in checks):
            break
    return checks
