"""The comparisons of Section 4: proposed vs ASMDAC (Table 5, Fig 11) and vs ASGRC (Table 7, Fig 12).

The proposed controller runs on the motor plant (voltage input) as everywhere else. ASMDAC and
ASGRC command wheel torques and neglect the actuators, so they run on the torque-input plant:
the same robot, friction (70) and chassis disturbance tau_d (74), no motor electrics (the voltage
disturbance tau_v (75) has no counterpart there). See derive/comparison.py for the readings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from wmrsab._runtime.engine import engine
from wmrsab._runtime.generated import load_model
from wmrsab.errors import ScenarioError
from wmrsab.parameters import parameter_vector
from wmrsab.reference import ReferenceData
from wmrsab.reference import build as build_reference
from wmrsab.result import INDEX_NAMES, Result, Status, from_arrays, indices_from_states, relative_change
from wmrsab.scenario import _SECTION_TYPES, Scenario, entries, refuse_unmodelled_keys, with_changes
from wmrsab.simulate import simulate

ASGRC_START = (1.0, -1.0, math.pi / 2)
HALVING_TOLERANCE = 0.01  # an index that changes by more than 1 % with the step halved has not converged
NOT_DEFINED = {"asmdac": ("e3",), "asgrc": ("e1", "e2"), "asmdac_kinematic": ("e3", "e4")}  # '-' in Tables 5 and 7


# the gains of Tables 4 and 6 are the [asmdac] and [asgrc] sections of the parameter table
Asmdac = _SECTION_TYPES["asmdac"]
Asgrc = _SECTION_TYPES["asgrc"]


def refuse_unmodelled(kind: str, sc: Scenario) -> None:
    """The torque plant implements every [robot] and [disturbance] key that is an input of its loop;
    any other key set to a non-default value is refused (not ignored), except those it leaves out
    by design (generated/model.json: not_modelled)."""
    loop = load_model().comparison_loops[kind]
    inputs, skip = set(loop["params"]), set(loop["not_modelled"])
    sections = ("robot", "disturbance")
    modelled = {
        f"{e['section']}.{e['key']}"
        for e in entries()
        if e["section"] in sections
        and (e["kind"] != "param" or f"{e['section']}.{e['key']}" in skip or f"{e['section']}.*" in skip
             or set(e["symbols"]) <= inputs)
    }  # fmt: skip
    refuse_unmodelled_keys(sc, sections, modelled, f"the torque-input comparison plant ({kind})")


def _params(kind: str, sc: Scenario, gains: Any) -> np.ndarray:
    refuse_unmodelled(kind, sc)
    sc = replace(sc, **{"asmdac" if kind == "asmdac_kinematic" else kind: gains})
    return parameter_vector(sc, names=load_model().comparison_loops[kind]["params"])


def _initial(kind: str, sc: Scenario, gains: Any, p: np.ndarray, ref: ReferenceData) -> np.ndarray:
    loop = load_model().comparison_loops[kind]
    x = dict.fromkeys(loop["state"], 0.0)
    x["x"], x["y"], x["theta"] = sc.initial.q
    x["x_ref"], x["y_ref"], x["theta_ref"] = ref.q0
    if kind == "asmdac_kinematic":
        pass  # the kinematic law's only state, xi1, starts at 0 as in the full ASMDAC loop
    elif kind == "asmdac":
        x["k_hat"] = gains.k_hat0
        x0 = np.array([x[n] for n in loop["state"]])
        y = engine().outputs(kind, np.zeros(1), x0[None, :], p, ref)[0]
        eta = [y[loop["outputs"].index(f"eta2_{i}")] for i in (1, 2)]
        x["ec0_1"], x["ec0_2"] = eta[0] - x["v"], eta[1] - x["w"]  # e_c(0) = eta2(0) - h'(0)
    else:
        x["h1_ref"] = 0.0  # the reference has travelled nothing at t = 0, like the robot
        x["theta_hat0"], x["theta_hat1"], x["theta_hat2"] = gains.theta_hat0
        x["gamma_hat"] = gains.gamma0
    return np.array([x[n] for n in loop["state"]], dtype=float)


def run_comparison(kind: str, sc: Scenario, gains: Any = None, h: float = 0.002) -> Result:
    """One torque-plant run of ASMDAC or ASGRC over [0, T] (classical RK4, step h); kind
    "asmdac_kinematic" runs ASMDAC's kinematic law (82)-(84) alone, with perfect velocity tracking.

    Args:
        kind: "asmdac", "asgrc" or "asmdac_kinematic".
        sc: the scenario: robot, reference, disturbance (74), start, T.
        gains: the controller's gains instead of the scenario's `[asmdac]` / `[asgrc]`.
        h: the RK4 step, s.

    Returns:
        The run's `Result` (its series include the wheel torques `tau1`, `tau2`).

    Example:
        >>> r = wmrsab.compare.run_comparison("asgrc", wmrsab.paper_scenario(ic=(1.0, -1.0, 1.5707963)))
        >>> r.controller
        'ASGRC'
    """
    section = "asmdac" if kind == "asmdac_kinematic" else kind
    gains = getattr(sc, section) if gains is None else gains
    sim = sc.simulation
    sub = round(sim.sample / h)
    if sub < 1 or abs(sub * h - sim.sample) > 1e-9 * sim.sample:
        raise ScenarioError(f"comparison step {h} must divide simulation.sample = {sim.sample}")
    loop = load_model().comparison_loops[kind]
    p = _params(kind, sc, gains)
    ref = build_reference(sc)
    x0 = _initial(kind, sc, gains, p, ref)
    eng = engine()
    n_out = round(sim.T / sim.sample)
    raw = eng.run(kind, x0, p, 0.0, h, n_out, sub, ref)
    t = sim.sample * np.arange(len(raw.states))
    outputs = eng.outputs(kind, t, raw.states, p, ref)
    if raw.completed:
        status, message = Status.OK, "completed"
        idx: dict[str, float | None] = dict(indices_from_states(raw.states, loop["state"], sim.T))
    else:
        status, message = Status.DIVERGED, f"diverged at t = {raw.bad_step * h:.4g} s"
        idx = dict.fromkeys(INDEX_NAMES, float("nan"))
    for k in NOT_DEFINED[kind]:
        idx[k] = None
    return from_arrays(
        sc, t, raw.states, loop["state"], outputs, loop["outputs"], status, message,
        indices=idx, controller=kind.upper(), plant="none (kinematics only)" if kind == "asmdac_kinematic"
        else "torque-input", engine=eng.name, reference=ref,
    )  # fmt: skip


@dataclass
class Comparison:
    proposed_main: Result
    asmdac: Result
    proposed_near: Result
    asgrc: Result
    asmdac_printed: Result
    halving: dict[str, dict[str, float]]  # relative index change with the step halved, per controller

    def printed_81_verdict(self) -> str:
        """The printed-(81) ASMDAC run in words: its indices only when they converge under step
        halving; a run whose heading wanders by whole turns gives numbers that mean nothing."""
        r, change = self.asmdac_printed, self.halving.get("ASMDAC (81) as printed", {})
        if r.status != "ok":
            return f"diverges ({r.message})"
        worst = max(change.values(), default=0.0)
        if worst > HALVING_TOLERANCE:
            return (
                f"does not converge: with the step halved its indices change by up to {worst:.0%} "
                f"(its heading ends {r.turns_off:+d} turns off the reference's)"
            )
        return ", ".join(f"{k} = {v:.6g}" for k, v in r.indices.items() if v is not None)

    def statuses(self) -> dict[str, dict[str, str]]:
        """ok | diverged of each run of Tables 5 and 7 (a diverged run's cells are null, not '–')."""
        return {
            "table5": {"proposed": str(self.proposed_main.status), "ASMDAC": str(self.asmdac.status)},
            "table7": {"proposed": str(self.proposed_near.status), "ASGRC": str(self.asgrc.status)},
        }

    def tables(self) -> dict[str, Any]:
        def idx(d):  # the four indices of Tables 5 and 7 (e2_wrapped is the Result's, not the tables')
            return {k: (None if d.get(k) is None or not math.isfinite(d[k]) else d[k]) for k in INDEX_NAMES}

        return {
            "table5": {"proposed": idx(self.proposed_main.indices), "ASMDAC": idx(self.asmdac.indices)},
            "table7": {"proposed": idx(self.proposed_near.indices), "ASGRC": idx(self.asgrc.indices)},
        }


def compare(
    sc: Scenario | None = None,
    asmdac: Any = None,
    asgrc: Any = None,
    h: float = 0.002,
    progress=None,
) -> Comparison:
    """Both comparisons of Section 4, each also with its step halved: Table 5 (the proposed law against
    ASMDAC from the main start) and Table 7 (against ASGRC from [1, -1, pi/2]).

    Args:
        sc: the scenario (the paper's by default); its `[asmdac]` and `[asgrc]` sections are the
            comparison controllers' gains (Tables 4 and 6).
        asmdac, asgrc: gains replacing the scenario's.
        h: the torque plants' RK4 step, s.
        progress: called with each finished run's name.

    Returns:
        A `Comparison`: its runs, the reproduced tables beside the paper's printed values, their ratio.

    Raises:
        ScenarioError: a scenario the comparison cannot run (a controller period, a key the torque
            plant does not model).

    Example:
        >>> c = wmrsab.compare.compare()
        >>> sorted(c.tables()["table5"])
        ['ASMDAC', 'proposed']"""
    sc = sc or Scenario()
    if sc.controller.period > 0:
        raise ScenarioError(
            "controller.period: the comparisons run every controller in continuous time (ASMDAC and ASGRC have no "
            "discrete form here); set it to 0"
        )
    asmdac, asgrc = asmdac or sc.asmdac, asgrc or sc.asgrc
    near = with_changes(sc, {"initial": {"q": ASGRC_START}})
    tick = progress or (lambda what: None)
    tick("proposed, main start")
    prop_main = simulate(sc)
    tick("ASMDAC, main start")
    am = run_comparison("asmdac", sc, asmdac, h)
    am_half = run_comparison("asmdac", sc, asmdac, h / 2)
    tick("ASMDAC with (81) as printed")
    am_printed = run_comparison("asmdac", sc, replace(asmdac, printed_81=True), h)
    am_printed_half = run_comparison("asmdac", sc, replace(asmdac, printed_81=True), h / 2)
    tick("proposed, start [1, -1, pi/2]")
    prop_near = simulate(near)
    tick("ASGRC, start [1, -1, pi/2]")
    ag = run_comparison("asgrc", near, asgrc, h)
    ag_half = run_comparison("asgrc", near, asgrc, h / 2)
    halving = {
        "ASMDAC": relative_change(am.indices, am_half.indices),
        "ASGRC": relative_change(ag.indices, ag_half.indices),
        "ASMDAC (81) as printed": relative_change(am_printed.indices, am_printed_half.indices),
    }
    return Comparison(prop_main, am, prop_near, ag, am_printed, halving)
