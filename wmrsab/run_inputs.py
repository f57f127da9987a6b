"""What a run starts from besides its parameters: the initial state of the closed loop, and each
state's share of the integrator's tolerances (shared by the continuous and the sampled loop)."""

from __future__ import annotations

from typing import Any

import numpy as np

from wmrsab._runtime.generated import Model, load_model
from wmrsab.reference import ReferenceData
from wmrsab.reference import build as build_reference
from wmrsab.result import INDEX_STATES
from wmrsab.scenario import Scenario


def initial_state(sc: Scenario, model: Model | None = None, ref: ReferenceData | None = None) -> np.ndarray:
    """Robot at rest at q(0), currents zero, h_d(0) = h(0) (so e(0) = 0), Theta_hat(0) = 0, the
    reference robot at the start of its trajectory."""
    model = model or load_model()
    ref = ref or build_reference(sc)
    x = dict.fromkeys(model.state, 0.0)
    x["x"], x["y"], x["theta"] = sc.initial.q
    x["x_ref"], x["y_ref"], x["theta_ref"] = ref.q0
    x["h_d1"], x["h_d2"] = 0.0, sc.initial.q[2]
    return np.array([x[n] for n in model.state], dtype=float)


def tolerance_scale(state: tuple[str, ...], sim: Any, currents: tuple[str, ...]) -> np.ndarray:
    """Per state, its tolerances as a multiple of rtol and atol (measured on the smoothed paper run,
    issue 14):
    - index_tol on the index integrals: they feed nothing back, so their error only accumulates.
      At 1e-3 they set the step only at the start (4,052 -> 4,193 steps), and the worst index error
      fell from 2.4e-5 to 4.9e-6 at T (from 3.5e-5 to 7.8e-6 over [0, T]).
    - current_tol on the armature currents: their local errors mostly decay within L/R. At 1 they
      held the step at 12.5 ms from 1 s to 25 s; at 10 the run takes 4,193 steps instead of 4,972,
      for an index error over [0, T] of 7.8e-6 instead of 6.9e-6."""
    scale = dict.fromkeys(INDEX_STATES, sim.index_tol) | dict.fromkeys(currents, sim.current_tol)
    return np.array([scale.get(name, 1.0) for name in state])
