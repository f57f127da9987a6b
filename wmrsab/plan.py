"""A run planned once: the scenario, the generated model's layout, the reference data, the
parameter vector and the initial state, computed once and handed to the back end (continuous,
sampled, MuJoCo), which returns the Result; and what tracking the reference exactly would demand,
computed on first use and shared by the warning before the run and the run folder's summary."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from wmrsab._runtime.generated import Model, load_model
from wmrsab.parameters import parameter_vector
from wmrsab.reference import ReferenceData
from wmrsab.reference import build as build_reference
from wmrsab.run_inputs import initial_state
from wmrsab.scenario import Scenario, check_size


@dataclass(frozen=True)
class RunPlan:
    """What every back end needs of a scenario, each built once per run."""

    scenario: Scenario
    model: Model
    reference: ReferenceData
    p: np.ndarray = field(repr=False)  # the generated functions' parameter input (model.json's params)
    x0: np.ndarray = field(repr=False)  # the closed loop's state at t = 0 (model.json's state)

    @property
    def sampled(self) -> bool:
        return self.scenario.controller.period > 0

    @property
    def x0_by_name(self) -> dict[str, float]:
        return dict(zip(self.model.state, (float(v) for v in self.x0)))

    @cached_property
    def feasibility(self) -> dict[str, Any]:
        """What tracking the reference exactly would demand (reference.feasibility), computed once."""
        from wmrsab.reference import feasibility

        return feasibility(self.scenario, self.reference)

    def with_scenario(self, sc: Scenario) -> RunPlan:
        """The plan of a scenario that differs in its integrator settings only (the same reference)."""
        return plan(sc, self.reference)


def plan(sc: Scenario, reference: ReferenceData | None = None) -> RunPlan:
    """Plan a run of sc: its size checked, its reference built and checked over [0, T], its
    parameter vector and initial state computed.

    Raises:
        ScenarioError: a run beyond the stated size limits, or a bad reference."""
    model = load_model()
    check_size(sc, len(model.state) + len(model.outputs))
    ref = build_reference(sc) if reference is None else reference
    return RunPlan(sc, model, ref, parameter_vector(sc, model), initial_state(sc, model, ref))
