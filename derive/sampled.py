"""The controller as a robot runs it: one discrete step per control period T_c (issue 24).

The continuous loop acts on the exact state at every instant. A robot samples the pose
q = [x, y, theta] and the speeds h' = [v, w] at t_k = k T_c, computes the voltages U_k from them,
from the reference posture q_ref(t_k) and from the controller's own state, and holds U_k until
t_{k+1}. The controller's state is what its integrators carry: h_d of (22), z1 (the integral of e
in (37)), the Taylor coefficients Theta_hat of both channels (65), and the travelled arc h1, which a
robot knows only as the integral of its measured v (odometry). The reference robot (10) is not
part of it: q_ref(t) is the trajectory's own (the caller's reference generator), as a robot reads
it from its planned path.

Discretisation: forward Euler for every integrator, xc_{k+1} = xc_k + T_c f(t_k, xc_k, m_k), as
firmware does. Its local error is O(T_c^2), so the sampled loop converges to the continuous one at
order 1 in T_c (the held U, a zero-order hold, is first order too, so a higher-order rule for the
integrators would not raise the order). f is the continuous loop's own right-hand side for these
states, with h1' = v; loop_checks.sampled_rows proves the emitted step against the emitted loop.
"""

from __future__ import annotations

import sympy as sp

from derive import closed_loop as CL
from derive import reference as R
from derive import symbols as sym
from derive import traction

T_c = sp.Symbol("T_c", positive=True)  # the control period: an input of the step, not a parameter

MEASURED = (sym.x, sym.y, sym.theta, sym.v, sym.w)  # what the controller reads at t_k
ARC = sp.Symbol("h1_odo", real=True)  # the controller's own h1: the Euler integral of the measured v
REFERENCE = (sym.x_r, sym.y_r, sym.th_r)  # q_ref(t_k): an input, from the trajectory
LAW_STATES = tuple(
    CL.STATE[len(sym.PLANT_STATE) + len(REFERENCE) : len(CL.STATE) - len(CL.J_idx)]
)  # h_d, z1, Theta_hat
STATE = (*LAW_STATES, ARC)
STATE_NAMES = tuple(str(v) for v in STATE)
MEASURED_NAMES = tuple(str(v) for v in MEASURED)
REFERENCE_NAMES = tuple(str(v) for v in REFERENCE)
# what the step returns at t_k: the voltages to hold, and the errors the indices (77)-(80) integrate
OUTPUT_NAMES = ("U1", "U2", "U1_raw", "U2_raw", "e_p1", "e_p2", "e_p3", "e1", "e2", "edot1", "edot2")


def rates(loop: CL.Loop) -> sp.Matrix:
    """f(t, xc, m): the continuous loop's rows of the controller's states, and h1' = v, in the
    measurement and the controller's arc (the plant's h1 replaced by ARC)."""
    first = len(sym.PLANT_STATE) + len(REFERENCE)
    rows = loop.rhs[first : first + len(LAW_STATES), 0]
    return sp.Matrix([*rows, sym.v]).xreplace({sym.h1: ARC})


def outputs(loop: CL.Loop) -> sp.Matrix:
    """U_k (saturated when the scenario says so), the law's demand U_raw and the errors at t_k, as
    the loop outputs them."""
    out = [loop.outputs[CL.OUTPUT_NAMES.index(n), 0] for n in OUTPUT_NAMES]
    # the controller clips at U_max only: the current limit is the drive's, applied between updates
    return sp.Matrix(out).xreplace({sym.h1: ARC, sym.cl_on: 0})


_STEPS: dict[int, tuple[CL.Loop, tuple[sp.Matrix, sp.Matrix]]] = {}


def step(loop: CL.Loop) -> tuple[sp.Matrix, sp.Matrix]:
    """(the outputs y_k, xc_{k+1}): one forward-Euler step of the controller; built once per loop
    object (the emitter, its checks and the long-run rows each ask for it)."""
    hit = _STEPS.get(id(loop))
    if hit is None or hit[0] is not loop:
        xc = sp.Matrix(STATE)
        hit = _STEPS[id(loop)] = (loop, (outputs(loop), xc + T_c * rates(loop)))
    U, nxt = hit[1]
    return U.copy(), nxt.copy()  # copies: a caller may edit its matrices


def clock_frequency() -> sp.Expr:
    """nu [rad/s] such that the step and the reference generator repeat after 2 pi / nu in t, or 0
    when they do not: a Taylor expansion point e0 != 0 makes the law read e0 t (sab.regressor), which
    grows. The export keeps its clock within [0, 2 pi / nu) when nu > 0 and the path is a closed
    form (its period from nu, to the last bit); long_run_checks proves the periodicity."""
    moving = sum(sp.Abs(e) for e in sym.e0)
    return sp.Piecewise((0, moving > 0), (R.frequency(), True))


def check_free_of_the_plant(loop: CL.Loop) -> None:
    """The step may read only what a robot measures: an unmeasured plant state (a current, the
    true arc) in it is a modelling error, stopped here."""
    U, nxt = step(loop)
    hidden = (U.free_symbols | nxt.free_symbols) & (set(sym.PLANT_STATE) - set(MEASURED))
    if hidden:
        raise ValueError(f"the controller step reads unmeasured plant states: {sorted(map(str, hidden))}")


# --- the plant between updates: U held (a zero-order hold), the reference robot beside it

U_HOLD = sp.symbols("U1_hold U2_hold", real=True)  # appended to the loop's parameters: set per period
ZOH_STATE = (*sym.PLANT_STATE, *REFERENCE)
ZOH_STATE_NAMES = tuple(str(v) for v in ZOH_STATE)
ZOH_PARAMS = (*CL.PARAMS, *U_HOLD)
ZOH_PARAM_NAMES = tuple(str(v) for v in ZOH_PARAMS)


def _held_plant(loop: CL.Loop) -> tuple[sp.Matrix, dict, dict, sp.Matrix]:
    """The loop's plant rates with U_HOLD, the disturbances (74)-(75) and friction (70); and the
    friction substitution, the inputs and tau_d it was built with."""
    dp = CL.driven(loop.reduced)
    inputs = dp.with_demand(list(U_HOLD))
    return dp.rates.xreplace(inputs), dp.fric, inputs, dp.tau_d


def held_loop(loop: CL.Loop) -> sp.Matrix:
    """The plant of the loop with the voltages U_HOLD (already saturated by the controller), the
    disturbances (74)-(75) and friction (70), and the reference robot (10): smooth between updates."""
    plant = _held_plant(loop)[0]
    qr_dot = sp.Matrix([sym.v_ref * sp.cos(sym.th_r), sym.v_ref * sp.sin(sym.th_r), sym.w_ref])  # (10)
    return sp.Matrix([*plant, *qr_dot])


def held_monitor(loop: CL.Loop) -> sp.Matrix:
    """CL.HELD_MONITOR_NAMES of the plant with U_HOLD: what the driver watches between updates."""
    plant, fric, inputs, td = _held_plant(loop)
    hddot = plant[4:6, 0]
    ct = traction.along_loop(loop.variant, hddot, CL.wheel_torques(loop.reduced, hddot, fric, inputs), td)
    return sp.Matrix([inputs[sym.U1], inputs[sym.U2], sym.i1, sym.i2, *CL.traction_monitor(ct)])
