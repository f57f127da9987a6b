"""The integrator of the closed loop: ETDRK4 (Cox & Matthews, J. Comput. Phys. 2002), with an
embedded error estimate for step-size control.

Why: the armature pole -R/L (about -1600 1/s) and its coupling to the wheel speeds through the
back-EMF and the controller's velocity feedback (entries of about 1e5 1/s in the Jacobian) are
three orders of magnitude faster than anything the controller does, and the horizon is 100 s.
ETDRK4 integrates a linear part x' = L x exactly and treats the rest N = f - L x explicitly.

L is the Jacobian of the closed loop with respect to the electromechanical block [v, w, i1, i2]
at the rest state (x = 0, t = 0), a function of the parameters only; every other state has L = 0,
where the method is classical RK4. With only the diagonal -R/L in L, the coupling left in N
costs stability (h = 20 ms diverged) and order (2-2.5 at h = 5 ms).

The method is consistent for any L: the step takes L and its phi-function matrices as an input
(`coefficients`, computed once per run by the runtime from `stiff_<variant>(p)` and h), so a
sweep changing p never recompiles, and an L that is only approximately the Jacobian (the
controller's adaptive terms move it by a few per cent) costs accuracy constants, not correctness.

Error estimate: the step also returns phi1(hL) (x4 - x2), where x2 = E x + h phi1 Nu + h phi2 (Nc - Nu)
is the second-order exponential method (ETD2RK) on the same stages. The filter phi1(hL) (Shampine's
idea for stiff estimates, here exact for the linear part) damps the estimate on the stiff modes,
whose local errors decay within L/R and do not propagate: unfiltered, the armature currents alone
held the step near 12 ms in the steady state where 25 ms is accurate (measured, issue 14).
"""

from __future__ import annotations

import casadi as ca

BLOCK = (4, 5, 6, 7)  # v, w, i1, i2 in the closed-loop state
# the coefficient input, in this order, each a block x block matrix stored column-major:
# L, exp(hL), exp(hL/2), (h/2) phi1(hL/2), the f1, f2, f3 of Cox & Matthews, h phi1(hL), h phi2(hL)
COEFFICIENTS = ("L", "E", "E_half", "P_half", "F1", "F2", "F3", "G1", "G2")


def n_coefficients(block: tuple[int, ...]) -> int:
    return len(COEFFICIENTS) * len(block) ** 2


def linear_part(f: ca.Function, nx: int, np_: int, nd: int, name: str, block: tuple[int, ...] = BLOCK) -> ca.Function:
    """L(p, d0): the Jacobian of f over block at the rest state x = 0, t = 0, with the reference's
    data input d0 at t = 0 (0 x 0 for no block)."""
    t, x, p, d = ca.SX.sym("t"), ca.SX.sym("x", nx), ca.SX.sym("p", np_), ca.SX.sym("d0", nd)
    blk = list(block)
    if not blk:
        return ca.Function(name, [p, d], [ca.SX(0, 0)], ["p", "d0"], ["L"])
    jac = ca.jacobian(f(t, x, p, d)[blk], x[blk])
    jac = ca.substitute(jac, ca.vertcat(t, x), ca.DM.zeros(nx + 1))
    return ca.Function(name, [p, d], [jac], ["p", "d0"], ["L"])


def etdrk4_step(
    f: ca.Function, nx: int, np_: int, nd: int, block: tuple[int, ...] = BLOCK,
    held: tuple[ca.Function, ca.Function] | None = None,
) -> ca.Function:  # fmt: skip
    """One step x(t) -> x(t + h) of x' = f(t, x, p, d(t)), split as L x + N(t, x, p) on block, and
    the step's filtered local error estimate (see the module docstring).

    held = (f_held(t, x, p, d, sigma), s(t, x, p, d)): the loop with its switching signs as an
    input sigma, and their arguments. With the input hold = 1 the step evaluates sigma = sign(s)
    once, at its start, and holds it over all stages, as a controller sampled at the step would:
    inside a step the right-hand side is then smooth, so the sliding mode's switching does not
    collapse the error-controlled step (a start on the reference took 425,570 steps with the sign
    evaluated at every stage). hold = 0 evaluates sign(s) at every stage: the loop f itself.

    d is the reference's time-varying data input, given at t, t + h/2 and t + h (input `d`, 3 nd
    values). With an empty block (a non-stiff loop) this is classical RK4 and c is empty."""
    t, h = ca.SX.sym("t"), ca.SX.sym("h")
    x, p = ca.SX.sym("x", nx), ca.SX.sym("p", np_)
    dd = ca.SX.sym("d", 3 * nd)
    hold = ca.SX.sym("hold")
    d_at = {0: dd[:nd], 1: dd[nd : 2 * nd], 2: dd[2 * nd :]}  # t, t + h/2, t + h
    sigma0 = ca.sign(held[1](t, x, p, d_at[0])) if held else None
    nb = len(block)
    c = ca.SX.sym("c", n_coefficients(block))
    mats = {name: ca.reshape(c[k * nb * nb : (k + 1) * nb * nb], nb, nb) for k, name in enumerate(COEFFICIENTS)}
    blk = list(block)
    rest = [i for i in range(nx) if i not in block]
    # on the states outside BLOCK (L = 0) the phi functions are 1, 1/2, 1/6, 1/24: plain RK4
    scalar = {"E": 1.0, "E_half": 1.0, "P_half": h / 2, "F1": h / 6, "F2": h / 3, "F3": h / 6, "G1": h, "G2": h / 2}

    def apply(name: str, y: ca.SX) -> ca.SX:
        out = ca.SX.zeros(nx)
        if blk:
            out[blk] = ca.mtimes(mats[name], y[blk])
        out[rest] = scalar[name] * y[rest]
        return out

    def N(tt, xx, stage):
        if held:
            sigma = hold * sigma0 + (1 - hold) * ca.sign(held[1](tt, xx, p, d_at[stage]))
            fx = held[0](tt, xx, p, d_at[stage], sigma)
        else:
            fx = f(tt, xx, p, d_at[stage])
        if not blk:
            return fx
        lin = ca.SX.zeros(nx)
        lin[blk] = ca.mtimes(mats["L"], xx[blk])
        return fx - lin

    Nu = N(t, x, 0)
    a = apply("E_half", x) + apply("P_half", Nu)
    Na = N(t + h / 2, a, 1)
    b = apply("E_half", x) + apply("P_half", Na)
    Nb = N(t + h / 2, b, 1)
    c_ = apply("E_half", a) + apply("P_half", 2 * Nb - Nu)
    Nc = N(t + h, c_, 2)
    x_next = apply("E", x) + apply("F1", Nu) + apply("F2", Na + Nb) + apply("F3", Nc)
    x_low = apply("E", x) + apply("G1", Nu) + apply("G2", Nc - Nu)
    err = apply("G1", x_next - x_low) / h
    return ca.Function(
        "step", [t, x, h, p, c, dd, hold], [x_next, err], ["t", "x", "h", "p", "c", "d", "hold"], ["x_next", "err"]
    )
