"""The local polish: from the best verified candidate, Nelder-Mead on the same cases.

The objective is smooth in the log of the gains away from the constraints' edges, so a local
method gains what a global sampler leaves at the end of its budget. It minimises the same exact
penalty CMA-ES is told (study.penalised), in the searched fields scaled to [0, 1] (log fields in
their log), clipped to the bounds; every evaluation runs every case in this process (a few
hundred ms) and the result is a candidate like any other: it is reported only if it passes the
verification (verify.select).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from wmrsab.tune.judge import Verdict, judge
from wmrsab.tune.spec import TuneSpec
from wmrsab.tune.study import Candidate, case_runs, penalised


def _to_unit(spec: TuneSpec, params: dict[str, Any]) -> np.ndarray:
    out = []
    for s in spec.search:
        lo, hi, v = s.low, s.high, float(params[s.name])
        out.append((math.log(v / lo) / math.log(hi / lo)) if s.log else (v - lo) / (hi - lo))
    return np.array(out)


def _from_unit(spec: TuneSpec, u: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for s, x in zip(spec.search, np.clip(u, 0.0, 1.0)):
        v = s.low * (s.high / s.low) ** x if s.log else s.low + x * (s.high - s.low)
        out[s.name] = round(float(v)) if s.integer else float(v)
    return out


def judge_here(spec: TuneSpec, params: dict[str, Any]) -> Verdict:
    """Every case of one candidate, run in this process."""
    from wmrsab.tune.margins import batch_function

    return judge(spec, batch_function(spec)(case_runs(spec, [Candidate(0, params)])))


def polish(spec: TuneSpec, start: dict[str, Any], evaluations: int) -> tuple[dict[str, Any], Verdict]:
    """(the best feasible parameters found, their verdict) in `evaluations` runs of every case, from
    start. The start itself is the answer when nothing better and feasible is found."""
    from scipy.optimize import minimize

    best: list[Any] = [start, judge_here(spec, start)]

    def f(u: np.ndarray) -> float:
        params = _from_unit(spec, u)
        v = judge_here(spec, params)
        if v.feasible and v.objectives[0] < best[1].objectives[0]:
            best[:] = [params, v]
        return penalised(spec, v)

    u0 = _to_unit(spec, start)
    simplex = np.vstack([u0] + [np.clip(u0 + 0.05 * np.eye(len(u0))[k], 0, 1) for k in range(len(u0))])
    minimize(
        f, u0, method="Nelder-Mead",
        options={"maxfev": max(evaluations - 1, 1), "initial_simplex": simplex, "xatol": 1e-4, "fatol": 1e-6},
    )  # fmt: skip
    return best[0], best[1]
