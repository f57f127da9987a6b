"""The controller as a robot runs it (`[controller] period > 0`): the discrete step of
derive/sampled.py every T_c, U held in between, on the analytic plant (compiled).

The plant with U held is smooth between updates, so the error-controlled ETDRK4 steps cross each
period without the held-sign device of the continuous loop and land on every update time; the
step's largest size is T_c divided by the smallest whole number that keeps it within h_max. The
indices (77)-(80) are the trapezoidal integrals of the controller's own e_p, e and e' over the
updates (as on the MuJoCo plant).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from wmrsab._runtime.engine import Adaptive, CompiledEngine, StepStats, engine
from wmrsab._runtime.inputs import BLOWUP
from wmrsab.errors import ScenarioError, WmrsabError
from wmrsab.plan import RunPlan
from wmrsab.result import INDEX_NAMES, WRAPPED_E2, Result, Status, from_arrays, wrapped_e2


def is_sampled(sc: Any) -> bool:
    return sc.controller.period > 0


def sensor_settings(sc: Any) -> np.ndarray | None:
    """[counts, odometry, r_w, b] of the driver's sensor model, or None when the controller reads
    the exact states (no encoder, the true pose, no noise)."""
    c = sc.controller
    if c.counts == 0 and c.pose == "true" and not any(c.noise_pose) and not any(c.noise_speed):
        return None
    return np.array([float(c.counts), 1.0 if c.pose == "odometry" else 0.0, sc.robot.r_w, sc.robot.b])


def sensor_noise(sc: Any, n_ctrl: int) -> np.ndarray | None:
    """The seeded additions to x, y, theta and both wheel speeds at each update, or None."""
    c = sc.controller
    sigma = np.array([*c.noise_pose, *c.noise_speed], float)
    if not sigma.any():
        return None
    return np.random.default_rng(c.seed).standard_normal((n_ctrl + 1, 5)) * sigma


def check_sampled(sc: Any) -> None:
    """What the sampled loop needs of the rest of the scenario: one line naming the key otherwise."""
    period, sim = sc.controller.period, sc.simulation
    if period > sim.T:
        raise ScenarioError(f"controller.period: must be <= simulation.T = {sim.T:g} s, got {period:g} s")
    if sim.integrator != "adaptive":
        raise ScenarioError(
            "controller.period: the sampled loop crosses each period by the adaptive integrator; "
            "integrator = 'fixed' is not implemented for it"
        )


def updates_and_sample(sim: Any, T_c: float) -> tuple[int, int]:
    """(the updates within T, the updates per output sample): the samples fall on updates, every
    whole number of periods nearest simulation.sample (at least one), so that a period need not
    divide the sample (the report's fine period grid); the run ends at the last update within T."""
    return math.floor(sim.T / T_c * (1 + 1e-12)), max(1, round(sim.sample / T_c))


def simulate_sampled(pl: RunPlan, backend: str, controller: Any = None, pil: bool = False) -> Result:
    """The sampled loop of a planned run; controller: a `wmrsab export` folder whose C (either
    precision) runs in the loop instead of the built-in step, with its own parameters (software in
    the loop)."""
    from wmrsab._runtime.controller import DiscreteController
    from wmrsab._runtime.sampled import SampledLayout, run_sampled
    from wmrsab.run_inputs import tolerance_scale

    sc, ref = pl.scenario, pl.reference
    check_sampled(sc)
    eng = engine(backend)
    if not isinstance(eng, CompiledEngine):
        raise WmrsabError("controller.period > 0: the sampled loop runs in compiled code only (no C compiler here)")
    sim, T_c = sc.simulation, sc.controller.period
    model = pl.model
    lay = SampledLayout.of(sim.variant)
    x_by_name = dict(zip(model.state, pl.x0))
    x0 = np.array([x_by_name[n] for n in lay.state])
    xc0 = DiscreteController.initial_state_of(lay.controller_state, x_by_name)
    p = np.r_[pl.p, 0.0, 0.0]
    exported: tuple[int, int | None] | None = None
    if controller is not None:
        from wmrsab.exported import ExportedController, StepRefused

        if pil:  # the step on the emulated Cortex-M4F, the plant here
            from wmrsab.pil import PilController

            board = PilController(controller, p[:-2], ref)
            exported = (board.address(), None)
            try:
                xc0 = board.initial_state(x_by_name)
            except BaseException:
                board.close()  # QEMU is running: stop it
                raise
        else:
            ext = ExportedController(controller, p[:-2], ref)
            exported = (ext.address("wmrsab_sil_step"), ext.context())
            xc0 = ext.initial_state(x_by_name)
    elif pil:
        raise ScenarioError("--pil: runs an exported controller on the emulated board; give --controller DIR")
    sub = max(1, math.ceil(T_c / sim.h_max - 1e-9))
    a = Adaptive(T_c / sub, sim.levels, sim.rtol, sim.atol, tol_scale=tolerance_scale(lay.state, sim, model.currents))
    stats = StepStats()
    n_ctrl, every = updates_and_sample(sim, T_c)
    try:
        raw = run_sampled(
            eng, lay, x0, p, xc0, ref, T_c, n_ctrl, every, a, sc.controller.delay, stats,
            sensor=sensor_settings(sc), noise=sensor_noise(sc, n_ctrl), exported=exported,
        )  # fmt: skip
    finally:
        if pil:
            board.close()
    if pil and board.error is not None and not isinstance(board.error, StepRefused):
        raise WmrsabError(f"--pil: {board.error}") from None  # the board failed, not the loop
    t = every * T_c * np.arange(len(raw.states))
    status, message = "ok", "completed"
    if not raw.completed:
        status = "diverged"
        message = (
            f"diverged at t = {stats.t_fail:.4g} s (non-finite or |value| > {BLOWUP:g}); series kept up to "
            f"t = {t[-1] if len(t) else 0.0:.4g} s"
        )
    indices = (
        {f"e{j + 1}": float(raw.J[j] / sim.T) for j in range(4)}
        if status == "ok"
        else dict.fromkeys(INDEX_NAMES, math.nan)
    )
    e_p3 = raw.outputs[:, lay.outputs.index("e_p3")]
    indices[WRAPPED_E2] = wrapped_e2(t, e_p3, sim.T) if status == "ok" else math.nan
    extra = {
        "integrator": "adaptive", "control_period": T_c, "delay": sc.controller.delay, "updates": raw.updates,
        "output_sample": every * T_c,
        "chatter_rms": max(raw.chatter) if status == "ok" else math.nan,
        "steps_accepted": stats.accepted, "steps_rejected": stats.rejected, "steps_forced": stats.forced,
        "h_smallest": stats.h_smallest, **({"t_diverged": stats.t_fail} if status != "ok" else {}),
        "dense": raw.peaks.summary(raw.demand),
        **({"pil_instructions": board.instructions()} if pil else {}),
        **({"controller_folder": str(controller)} if controller is not None else {}),
    }  # fmt: skip
    return from_arrays(
        sc, t, np.hstack([raw.states, raw.controller]), (*lay.state, *lay.controller_state), raw.outputs,
        lay.outputs, Status(status), message, indices=indices, engine=f"{eng.name}, sampled",
        reference=ref, plant=f"analytic ({sim.variant}), controller every {T_c:g} s", extra=extra, plan=pl,
    )  # fmt: skip
