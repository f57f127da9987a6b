"""The comparisons of Section 4: proposed vs ASMDAC (Table 5, Fig 11) and vs ASGRC (Table 7, Fig 12).

The proposed controller runs on the motor plant (voltage input) as everywhere else. ASMDAC and
ASGRC command wheel torques and neglect the actuators, so they run on the torque-input plant:
the same robot, friction (70) and chassis disturbance tau_d (74), no motor electrics (the voltage
disturbance tau_v (75) has no counterpart there). See derive/comparison.py for the readings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from wmrsab._engine import engine
from wmrsab._generated import load_model
from wmrsab.errors import ScenarioError
from wmrsab.scenario import Scenario, _check_numbers, with_changes
from wmrsab.simulate import Result, indices_from_states, parameter_values, simulate

ASGRC_START = (1.0, -1.0, math.pi / 2)
NOT_DEFINED = {"asmdac": ("e3",), "asgrc": ("e1", "e2")}  # '-' in Tables 5 and 7


@dataclass(frozen=True)
class Asmdac:
    """Table 4, and the initial values the paper leaves open (xi1 = D_hat = k_hat = 0)."""

    Q: float = 0.5
    P: float = 1.0
    N: float = 1.0
    beta: float = 9.5
    zeta: float = 0.0001
    l1: float = -20.0
    l2: float = -25.0
    gamma1: float = 5.0
    gamma2: float = 10.0
    k_d: float = 0.365
    k_e: float = 2.5
    k_f: float = 1.5
    printed_81: bool = False  # True: the feedforward of (81) exactly as printed (see VERIFICATION.md)
    k_hat0: float = 0.0

    def __post_init__(self) -> None:
        _check_numbers("asmdac", self, skip=("printed_81",))
        if self.l1 >= 0 or self.l2 >= 0:
            raise ScenarioError("asmdac.l1, asmdac.l2: L of (85) must be negative definite")


@dataclass(frozen=True)
class Asgrc:
    """Table 6, and the initial values (93) only bounds: theta_hat_j(0) > 0, gamma(0) > beta."""

    alpha: tuple[float, float, float] = (10.0, 10.0, 10.0)
    alpha3: float = 10.0
    zeta: float = 0.1
    w: float = 0.9
    beta: float = 10.0
    G: tuple[float, float] = (100.0, 100.0)
    Omega: tuple[float, float] = (0.8, 0.8)
    theta_hat0: tuple[float, float, float] = (0.1, 0.1, 0.1)
    gamma0: float = 10.5

    def __post_init__(self) -> None:
        if min(self.theta_hat0) <= 0 or self.gamma0 <= self.beta:
            raise ScenarioError("asgrc.theta_hat0 / gamma0: (93) needs theta_hat_j(0) > 0 and gamma(0) > beta")


@dataclass
class ComparisonRun:
    """Named series of one torque-plant run and its indices (77)-(80)."""

    name: str
    t: np.ndarray
    states: np.ndarray
    outputs: np.ndarray
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    status: str
    message: str
    indices: dict[str, float | None] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        if key in self.state_names:
            return self.states[:, self.state_names.index(key)]
        return self.outputs[:, self.output_names.index(key)]

    @property
    def q(self) -> np.ndarray:
        return self.states[:, 0:3]

    @property
    def q_ref(self) -> np.ndarray:
        return self.states[:, 6:9]


def _params(kind: str, sc: Scenario, gains: Asmdac | Asgrc) -> np.ndarray:
    model = load_model()
    v = parameter_values(sc, model)
    r = sc.robot
    v.update({"b0": r.b, "d0": r.d, "I_w0": r.I_w, "m_c0": r.m_c, "r_w0": r.r_w})  # the controller's nominal model
    if isinstance(gains, Asmdac):
        v.update(
            {
                k: float(getattr(gains, k))
                for k in ("Q", "P", "N", "beta", "zeta", "l1", "l2", "gamma1", "gamma2", "k_d", "k_e", "k_f")
            }
        )
        v["printed_81"] = 1.0 if gains.printed_81 else 0.0
    else:
        v.update({f"alpha{j}": gains.alpha[j] for j in range(3)})
        v.update({"alpha3": gains.alpha3, "zeta_g": gains.zeta, "w_g": gains.w, "beta_g": gains.beta})
        v.update({"G_1": gains.G[0], "G_2": gains.G[1], "Omega_1": gains.Omega[0], "Omega_2": gains.Omega[1]})
    return np.array([v[n] for n in model.comparison_loops[kind]["params"]], dtype=float)


def _initial(kind: str, sc: Scenario, gains: Asmdac | Asgrc, p: np.ndarray) -> np.ndarray:
    loop = load_model().comparison_loops[kind]
    x = dict.fromkeys(loop["state"], 0.0)
    x["x"], x["y"], x["theta"] = sc.initial.q
    x["x_ref"], x["y_ref"], x["theta_ref"] = sc.reference.q0
    if isinstance(gains, Asmdac):
        x["k_hat"] = gains.k_hat0
        x0 = np.array([x[n] for n in loop["state"]])
        y = engine().outputs(kind, np.zeros(1), x0[None, :], p)[0]
        eta = [y[loop["outputs"].index(f"eta2_{i}")] for i in (1, 2)]
        x["ec0_1"], x["ec0_2"] = eta[0] - x["v"], eta[1] - x["w"]  # e_c(0) = eta2(0) - h'(0)
    else:
        x["h1_ref"] = 0.0  # the reference has travelled nothing at t = 0, like the robot
        x["theta_hat0"], x["theta_hat1"], x["theta_hat2"] = gains.theta_hat0
        x["gamma_hat"] = gains.gamma0
    return np.array([x[n] for n in loop["state"]], dtype=float)


def run_comparison(kind: str, sc: Scenario, gains: Asmdac | Asgrc, h: float = 0.002) -> ComparisonRun:
    """One torque-plant run of ASMDAC or ASGRC over [0, T] (classical RK4, step h)."""
    sim = sc.simulation
    sub = round(sim.sample / h)
    if sub < 1 or abs(sub * h - sim.sample) > 1e-9 * sim.sample:
        raise ScenarioError(f"comparison step {h} must divide simulation.sample = {sim.sample}")
    loop = load_model().comparison_loops[kind]
    p = _params(kind, sc, gains)
    x0 = _initial(kind, sc, gains, p)
    eng = engine()
    n_out = round(sim.T / sim.sample)
    raw = eng.run(kind, x0, p, 0.0, h, n_out, sub)
    t = sim.sample * np.arange(len(raw.states))
    outputs = eng.outputs(kind, t, raw.states, p)
    if raw.completed:
        status, message = "ok", "completed"
        idx: dict[str, float | None] = dict(indices_from_states(raw.states, loop["state"], sim.T))
    else:
        status, message = "diverged", f"diverged at t = {raw.bad_step * h:.4g} s"
        idx = dict.fromkeys(("e1", "e2", "e3", "e4"), float("nan"))
    for k in NOT_DEFINED[kind]:
        idx[k] = None
    return ComparisonRun(kind, t, raw.states, outputs, loop["state"], loop["outputs"], status, message, idx)


@dataclass
class Comparison:
    proposed_main: Result
    asmdac: ComparisonRun
    proposed_near: Result
    asgrc: ComparisonRun
    asmdac_printed: ComparisonRun
    halving: dict[str, dict[str, float]]  # relative index change with the step halved, per controller

    def tables(self) -> dict[str, Any]:
        def idx(d):
            return {k: (None if v is None or not math.isfinite(v) else v) for k, v in d.items()}

        return {
            "table5": {"proposed": idx(self.proposed_main.indices), "ASMDAC": idx(self.asmdac.indices)},
            "table7": {"proposed": idx(self.proposed_near.indices), "ASGRC": idx(self.asgrc.indices)},
        }


def _rel_change(a: dict, b: dict) -> dict[str, float]:
    return {k: abs(a[k] - b[k]) / abs(b[k]) for k in a if a[k] is not None and b[k] is not None and b[k] != 0}


def compare(
    sc: Scenario | None = None,
    asmdac: Asmdac | None = None,
    asgrc: Asgrc | None = None,
    h: float = 0.002,
    progress=None,
) -> Comparison:
    """Both comparisons of Section 4, each also with its step halved."""
    sc = sc or Scenario()
    asmdac, asgrc = asmdac or Asmdac(), asgrc or Asgrc()
    near = with_changes(sc, {"initial": {"q": ASGRC_START}})
    tick = progress or (lambda what: None)
    tick("proposed, main start")
    prop_main = simulate(sc)
    tick("ASMDAC, main start")
    am = run_comparison("asmdac", sc, asmdac, h)
    am_half = run_comparison("asmdac", sc, asmdac, h / 2)
    tick("ASMDAC with (81) as printed")
    am_printed = run_comparison("asmdac", sc, replace(asmdac, printed_81=True), h)
    tick("proposed, start [1, -1, pi/2]")
    prop_near = simulate(near)
    tick("ASGRC, start [1, -1, pi/2]")
    ag = run_comparison("asgrc", near, asgrc, h)
    ag_half = run_comparison("asgrc", near, asgrc, h / 2)
    halving = {"ASMDAC": _rel_change(am.indices, am_half.indices), "ASGRC": _rel_change(ag.indices, ag_half.indices)}
    return Comparison(prop_main, am, prop_near, ag, am_printed, halving)
