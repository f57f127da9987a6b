"""[constraints] period_margin and delay_margin: each case's local period bound and delay margin
(wmrsab.analysis) beside its run's row, computed where the case runs (a worker)."""

from __future__ import annotations

import json
from collections.abc import Callable
from functools import partial
from typing import Any

from wmrsab.scenario import Scenario


def _linear_key(sc: Scenario) -> str:
    """What the linearisation reads of a scenario: all but the start and the controller settings
    (a tune's cases differ by their start: one linearisation serves them all)."""
    d = sc.to_dict()
    d.pop("initial", None)
    d.pop("controller", None)
    return json.dumps(d, sort_keys=True, default=list)


_BOUNDS: dict[str, tuple[float, Any]] = {}  # _linear_key -> (period bound, Linearisation), in this process
_KEPT = 64


def _bound(sc: Scenario) -> tuple[float, Any]:
    """sc's period bound and linearisation, computed once per _linear_key (not per case: the key,
    not the scenario, is what the cache looks up)."""
    from wmrsab.analysis import linearise

    key = _linear_key(sc)
    if key not in _BOUNDS:
        if len(_BOUNDS) >= _KEPT:
            _BOUNDS.pop(next(iter(_BOUNDS)))  # the oldest: a tune moves on from its earlier candidates
        lin = linearise(sc)
        _BOUNDS[key] = (lin.period_bound(), lin)
    return _BOUNDS[key]


def margins(sc: Scenario, period: float) -> dict[str, float]:
    """period_ratio: the period bound over the case's control period (its own, else the tune's);
    delay_margin: the whole periods of delay it tolerates there (-1: unstable without delay)."""
    T_c = sc.controller.period or period
    bound, lin = _bound(sc)
    m = lin.delay_margin(T_c)
    return {"period_bound": bound, "period_ratio": bound / T_c, "delay_margin": -1.0 if m is None else float(m)}


def with_margins(batch: list[tuple[int, Scenario]], period: float, rows_of: Callable) -> list[dict[str, Any]]:
    """rows_of(batch) and each case's margins in its row."""
    rows = rows_of(batch)
    for row, (_, sc) in zip(rows, batch):
        row.update(margins(sc, period))
    return rows


def batch_function(spec: Any, mujoco: bool = False) -> Callable:
    """The function that runs a batch of the spec's cases: the sweep's, with the margins when the
    spec constrains them."""
    from wmrsab.sweep.run import mujoco_batch, run_batch

    rows_of = mujoco_batch if mujoco else run_batch
    con = spec.constraints
    if con.period_margin is None and con.delay_margin is None:
        return rows_of
    return partial(with_margins, period=spec.margin_period(), rows_of=rows_of)
