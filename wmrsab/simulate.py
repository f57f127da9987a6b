"""simulate(scenario) -> Result: the whole closed loop in compiled code, decimated outputs, indices."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, NamedTuple

import numpy as np

from wmrsab._runtime.engine import Adaptive, Peaks, StepStats, engine
from wmrsab._runtime.generated import load_model
from wmrsab._runtime.inputs import BLOWUP
from wmrsab.errors import ScenarioError
from wmrsab.parameters import RULES, parameter_values, parameter_vector
from wmrsab.plan import RunPlan, plan
from wmrsab.reference import ReferenceData
from wmrsab.result import (
    INDEX_NAMES,
    WRAPPED_E2,
    Result,
    Status,
    from_arrays,
    indices_from_states,
    wrapped_e2,
)
from wmrsab.run_inputs import initial_state, tolerance_scale
from wmrsab.scenario import Scenario

__all__ = [
    "RULES", "initial_state", "integrate", "parameter_values", "parameter_vector", "refined", "simulate",
    "tolerance_scale",
]  # fmt: skip


def simulate(sc: Scenario, *, backend: str = "auto", controller: Any = None, pil: bool = False) -> Result:
    """Run one scenario over [0, T] in compiled code. A run that diverges keeps its series up to that point.

    Args:
        sc: the scenario (`wmrsab.paper_scenario()`, `wmrsab.scenario.load(FILE)`, `with_changes`).
            `controller.period > 0` runs the discrete controller, U held over each period.
        backend: "auto" (the compiled library, built once into the cache; CasADi's virtual machine
            after one warning when no C compiler works), "compiled" (refuse to fall back) or "vm"
            (the virtual machine: slower, the same functions).
        controller: a `wmrsab export` folder whose C runs in the loop (software in the loop).
        pil: with `controller`, run the export on an emulated Cortex-M4F (QEMU).

    Returns:
        The run's `Result` (status `ok` or `diverged`).

    Raises:
        ScenarioError: a value the run cannot take (one line naming the field; exit 2 on the CLI).
        StaleGeneratedCode: generated/ does not match its manifest (exit 3).
        CompilerUnavailable: no C compiler to build the library, with backend="compiled".

    Example:
        >>> r = wmrsab.simulate(wmrsab.paper_scenario(ic=(1.0, -1.0, 1.5707963)))
        >>> r.status.name
        'OK'

    The default integrator is error-controlled (steps h_max / 2^k on a dyadic grid through every
    sample time; steps at the floor h_max / 2^levels that miss the tolerance are accepted and named
    in the message), so a divergence there is the loop's. With integrator = "fixed" and
    simulation.refine_on_divergence (the default) a divergence is checked once at a quarter of both
    steps: if the finer run completes, the divergence was the integrator's (a stability limit of the
    fixed linear part when the robot turns fast) and the finer run is returned; if it diverges
    again, the finer run is returned with both messages."""
    return run_plan(plan(sc), backend=backend, controller=controller, pil=pil)


def run_plan(pl: RunPlan, *, backend: str = "auto", controller: Any = None, pil: bool = False) -> Result:
    """A planned run on the analytic plant: sampled when the scenario has a period, else continuous
    (with the fixed step's one refinement on a numerical divergence). The Result carries the plan."""
    from wmrsab.sampled import simulate_sampled

    if pl.sampled:
        return simulate_sampled(pl, backend, controller, pil)
    if controller is not None or pil:
        raise ScenarioError("--controller: an exported controller runs sampled; set controller.period > 0")
    first = _simulate(pl, backend)
    sim = pl.scenario.simulation
    if first.status == "ok" or not sim.refine_on_divergence or sim.integrator == "adaptive":
        return first
    fine_sim = replace(sim, h=sim.h / 4, h_start=sim.h_start / 4, refine_on_divergence=False)
    fine = _simulate(pl.with_scenario(replace(pl.scenario, simulation=fine_sim)), backend)
    if fine.status == "ok":
        fine.message = (
            f"completed at h = {fine_sim.h:g} s after a numerical divergence at h = {sim.h:g} s ({first.message})"
        )
    else:
        fine.message += f" (and again at a quarter of the step, h = {fine_sim.h:g} s)"
    return fine


def refined(sim: Any) -> Any:
    """The integrator settings one refinement finer: the adaptive step's tolerances / 10 and h_max / 2,
    or both fixed steps halved.

    Args:
        sim: a scenario's `[simulation]` section (`sc.simulation`).

    Returns:
        The section one refinement finer; a scenario with it:
        `dataclasses.replace(sc, simulation=refined(sc.simulation))`.

    Example:
        >>> sim = wmrsab.paper_scenario().simulation
        >>> refined(sim).rtol == sim.rtol / 10 and refined(sim).h_max == sim.h_max / 2
        True"""
    if sim.integrator == "adaptive":
        return replace(sim, rtol=sim.rtol / 10, atol=sim.atol / 10, h_max=sim.h_max / 2)
    return replace(sim, h=sim.h / 2, h_start=sim.h_start / 2)


CHUNK_STEPS = 200_000  # about 0.3 s of compiled work per call


def _simulate(pl: RunPlan, backend: str) -> Result:
    sc, model, ref, p = pl.scenario, pl.model, pl.reference, pl.p
    eng = engine(backend)
    sim = sc.simulation
    variant = sim.variant
    states, t, status, message, extra = integrate(sc, backend, ref, p, pl.x0)
    outputs = eng.outputs(variant, t, states, p, ref)
    indices = (
        indices_from_states(states, model.state, sim.T) if status == "ok" else dict.fromkeys(INDEX_NAMES, math.nan)
    )
    e_p3 = outputs[:, model.outputs.index("e_p3")]
    indices[WRAPPED_E2] = wrapped_e2(t, e_p3, sim.T) if status == "ok" else math.nan
    return from_arrays(
        sc, t, states, model.state, outputs, model.outputs, Status(status), message,
        indices=indices, engine=eng.name, reference=ref, plant=f"analytic ({variant})", extra=extra, plan=pl,
    )  # fmt: skip


class Integration(NamedTuple):
    """What integrating a scenario gives: the states at the sample times over [0, T] (fewer when the
    run diverged), those times, ok | diverged, a message, and the integrator's statistics."""

    states: np.ndarray
    t: np.ndarray
    status: str
    message: str
    stats: dict[str, Any]


def integrate(
    sc: Scenario, backend: str, ref: ReferenceData, p: np.ndarray | None = None, x0: np.ndarray | None = None
) -> Integration:
    """The scenario integrated over [0, T] in compiled code (see Integration)."""
    model = load_model()
    eng = engine(backend)
    p = parameter_vector(sc, model) if p is None else p
    x0 = initial_state(sc, model, ref) if x0 is None else x0
    run = _run_adaptive if sc.simulation.integrator == "adaptive" else _run_fixed
    blocks, times, status, message, extra = run(eng, sc.simulation.variant, x0, p, sc, ref)
    return Integration(np.vstack(blocks), np.concatenate(times), status, message, extra)


def adaptive_settings(eng: Any, variant: str, sim: Any) -> Adaptive:
    """The error-controlled run's settings for one loop: the scenario's steps and tolerances, and
    each state's tolerance scale."""
    scale = tolerance_scale(eng.model.layout(variant)["state"], sim, eng.model.currents)
    return Adaptive(sim.h_max, sim.levels, sim.rtol, sim.atol, tol_scale=scale)


def _run_adaptive(eng: Any, variant: str, x0: np.ndarray, p: np.ndarray, sc: Scenario, ref: ReferenceData):
    sim = sc.simulation
    a = adaptive_settings(eng, variant, sim)
    c = eng.step_ladder(variant, p, ref, a)
    peaks = Peaks(eng.model.monitors[variant])
    stats = StepStats(peaks=peaks)
    n_out = round(sim.T / sim.sample)
    sub = round(sim.sample / sim.h_max)
    per_call = max(1, CHUNK_STEPS // sub)
    blocks, times = [x0[None, :]], [np.array([0.0])]
    status, message, x, t_diverged = "ok", "completed", x0, math.nan
    for k0 in range(0, n_out, per_call):
        k1 = min(n_out, k0 + per_call)
        raw = eng.run_adaptive(variant, x, p, c, k0 * sim.sample, k1 - k0, sub, ref, a, stats)
        blocks.append(raw.states[1:])
        times.append(sim.sample * np.arange(k0 + 1, k0 + len(raw.states)))
        x = raw.states[-1]
        if not raw.completed:
            status = "diverged"
            last = times[-1][-1] if len(times[-1]) else k0 * sim.sample
            message = f"diverged at t = {stats.t_fail:.4g} s (non-finite or |state| > {BLOWUP:g}); series kept up to t = {last:.4g} s"
            t_diverged = stats.t_fail
            break
    if stats.forced:
        message += (
            f"; {stats.forced} steps at the smallest step h_max / 2^levels = {sim.h_max / 2**sim.levels:.3g} s were "
            "accepted above tolerance (a discontinuity, such as the sign law's switching)"
        )
    extra = {
        "integrator": "adaptive",
        "steps_accepted": stats.accepted,
        "steps_rejected": stats.rejected,
        "steps_forced": stats.forced,
        "h_smallest": stats.h_smallest,
        **({"t_diverged": t_diverged} if status != "ok" else {}),
        "dense": peaks.summary(),
    }
    return blocks, times, status, message, extra


def _run_fixed(eng: Any, variant: str, x0: np.ndarray, p: np.ndarray, sc: Scenario, ref: ReferenceData):
    sim = sc.simulation
    t_start = min(sim.t_start, sim.T)
    phases = [(0.0, t_start, sim.h_start), (t_start, sim.T, sim.h)] if t_start > 0 else [(0.0, sim.T, sim.h)]
    blocks, times = [x0[None, :]], [np.array([0.0])]
    status, message = "ok", "completed"
    x, steps = x0, 0
    peaks = Peaks(eng.model.monitors[variant])
    for t0, t1, h in phases:
        n_out = round((t1 - t0) / sim.sample)
        if n_out <= 0:
            continue
        sub = round(sim.sample / h)
        # in chunks of at most CHUNK_STEPS steps: Python sees Ctrl-C between two compiled calls
        per_call = max(1, CHUNK_STEPS // sub)
        for k0 in range(0, n_out, per_call):
            k1 = min(n_out, k0 + per_call)
            tk = t0 + k0 * sim.sample
            raw = eng.run(variant, x, p, tk, h, k1 - k0, sub, ref, peaks)
            blocks.append(raw.states[1:])
            times.append(t0 + sim.sample * np.arange(k0 + 1, k0 + len(raw.states)))
            x = raw.states[-1]
            if not raw.completed:
                status = "diverged"
                last = times[-1][-1] if len(times[-1]) else tk
                t_diverged = tk + raw.bad_step * h
                message = f"diverged at t = {t_diverged:.4g} s (non-finite or |state| > {BLOWUP:g}); series kept up to t = {last:.4g} s"
                break
            steps += (len(raw.states) - 1) * sub
        if status != "ok":
            break
    extra = {"integrator": "fixed", "steps_accepted": steps, "dense": peaks.summary()}
    if status != "ok":
        extra["t_diverged"] = t_diverged
    return blocks, times, status, message, extra
