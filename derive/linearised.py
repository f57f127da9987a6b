"""The loop linearised where it has settled: error coordinates, the equilibrium, the Jacobians (issue 36).

On the constant-speed shapes (circle and line), with the disturbances (74)-(75) off and the Taylor
expansion points e0 = e0' = 0, the loop is invariant under moving the robot, its reference and its
integrators together (a rigid motion of the plane, a shift of the arc). It is then an autonomous
system in the error coordinates

    xi = (e_p1, e_p2, e_p3, e1, e2, v, w, i1, i2, z1_1, z1_2, Theta_hat_1, Theta_hat_2)

with e_p of (17), e = h_d - [h1, theta] of (37). Its rates are derived from the closed loop itself,
never written anew: xi' = D phi(X) f(X) at a state X = psi(xi) with the reference robot at the
origin (linearised_checks proves the result independent of that choice at seeded states, times
and poses, but for the reference's heading: HEADING).

The equilibrium is the settled loop: no error, the reference speeds, the currents and voltages of
the steady motion (the inverse dynamics at h'' = 0), z1 = 0, Theta_hat_i0 = U_i. The higher Taylor
coefficients Theta_hat_ij (j >= 1) are a continuum of equilibria: at e = e' = z1 = 0 their
regressor entries vanish, so they neither move nor move anything. Their rows and columns of the
Jacobian vanish there, which gives a zero eigenvalue each (eigenvalue 1 of a period map); the
analysis removes them and linearises on the transverse states, at a stated point of the continuum
(they change the slope of U in z, so where the loop settles on it matters; FREE).

The sampled loop of sampled.py in the same coordinates: between updates the plant moves with U
held (xi' = F_h(xi, U): the pose errors, the speeds, the currents, and e2 by -w) and the controller
holds its states; at each update forward Euler adds T_c c(xi). Its one-period map is
xi_{k+1} = Flow_{T_c}(xi_k; U(xi_k)) + T_c c(xi_k), linearised as
Phi = e^{A_h T_c} + Gamma_h G + T_c C (Gamma_h the zero-order hold of B_h): the runtime
(wmrsab.analysis) discretises with python-control; linearised_checks proves Phi -> I + T_c A.
"""

from __future__ import annotations

import sympy as sp

from derive import closed_loop as CL
from derive import kinematics as K
from derive import plant as P
from derive import sampled
from derive import symbols as sym

# The reference's heading, an input: the friction (70) acts on q' in the world frame, so its Coulomb
# term f_c sgn(q') depends on the heading. On a line the heading is constant and the settled loop an
# equilibrium; on a circle the Coulomb term's components switch sign every quarter turn and the
# settled loop is a periodic orbit through the equilibria of each heading. Even with friction_sign =
# 'sign' the term's projection on the heading, f_c (|cos theta| + |sin theta|) at speed, has a slope
# in theta: the Jacobian turns a little with the heading (wmrsab.analysis.bounds_over_headings
# measures the bound's spread).
HEADING = sp.Symbol("heading_ref", real=True)
E_SYM = sp.symbols("e1 e2", real=True)  # e = h_d - [h1, theta]: the states e1, e2 of the error loop
THETA_HAT = (*CL.CH[0].theta_hat, *CL.CH[1].theta_hat)
STATE = (*K.ep, *E_SYM, sym.v, sym.w, sym.i1, sym.i2, CL.CH[0].z1, CL.CH[1].z1, *THETA_HAT)
STATE_NAMES = tuple(str(s) for s in STATE)
# the continuum of equilibria: the Taylor coefficients above the constant one, both channels
FREE = tuple(s for c in CL.CH for s in c.theta_hat[1:])
FREE_NAMES = tuple(str(s) for s in FREE)


def _error_map(X: dict[str, sp.Expr]) -> sp.Matrix:
    """phi: the error coordinates of a loop state given by name (plant, reference robot, h_d, z1,
    Theta_hat, and the arc the controller uses)."""
    q = sp.Matrix([X["x"], X["y"], X["theta"]])
    q_ref = sp.Matrix([X["x_ref"], X["y_ref"], X["theta_ref"]])
    e_p = K.rotation(X["theta"]) * (q_ref - q)
    e = [X["h_d1"] - X["arc"], X["h_d2"] - X["theta"]]
    rest = [X[n] for n in ("v", "w", "i1", "i2", "z1_1", "z1_2", *(str(s) for s in THETA_HAT))]
    return sp.Matrix([*e_p, *e, *rest])


def _representative() -> dict[sp.Symbol, sp.Expr]:
    """psi: a loop state with the error coordinates xi, the reference robot at the origin with the
    heading HEADING, the arc at 0 (the loop's invariance makes any other position and arc give the
    same rates; the heading it cannot, see HEADING)."""
    e_p1, e_p2, e_p3 = K.ep
    theta = HEADING - e_p3  # e_p3 = theta_ref - theta
    c, s = sp.cos(theta), sp.sin(theta)
    return {
        sym.x_r: sp.Integer(0), sym.y_r: sp.Integer(0), sym.th_r: HEADING,
        sym.theta: theta, sym.x: -(c * e_p1 - s * e_p2), sym.y: -(s * e_p1 + c * e_p2),
        sym.h1: sp.Integer(0), CL.h_d[0]: E_SYM[0], CL.h_d[1]: E_SYM[1] + theta,
    }  # fmt: skip


def _by_name(syms) -> dict[str, sp.Expr]:
    return {str(s): s for s in syms}


def error_rates(loop: CL.Loop) -> sp.Matrix:
    """xi' = D phi(X) f(X) at X = psi(xi): the continuous loop in error coordinates."""
    named = _by_name(CL.STATE)
    named["arc"] = sym.h1
    phi = _error_map(named)
    X = sp.Matrix(CL.STATE)
    rates = phi.jacobian(X) * loop.rhs
    return rates.xreplace(_representative()).xreplace(dict.fromkeys(CL.J_idx, 0))


def equilibrium(loop: CL.Loop) -> sp.Matrix:
    """xi* of the constant-speed shapes: the steady motion at v_const, w_const, Theta_hat_i0 = U_i
    (the law's constant term is all that is left of (63) there), FREE as given (free symbols)."""
    U, current, _ = P.inverse_dynamics(loop.reduced)
    steady = {sym.theta: HEADING, sym.v: sym.v_const, sym.w: sym.w_const, sym.vd: 0, sym.wd: 0}
    U, current = U.xreplace(steady), current.xreplace(steady)
    values = {s: sp.Integer(0) for s in STATE}
    values.update({sym.v: sym.v_const, sym.w: sym.w_const, sym.i1: current[0], sym.i2: current[1]})
    for c, u in zip(CL.CH, U):
        values[c.theta_hat[0]] = u / c.mask[0]  # the mask's constant entry is 1 (orders >= 0)
    values.update({s: s for s in FREE})
    return sp.Matrix([values[s] for s in STATE])


# --- the sampled loop in the same coordinates


def _sampled_named() -> dict[str, sp.Expr]:
    named = _by_name((*sampled.ZOH_STATE, *sampled.STATE))
    named["arc"] = sampled.ARC  # e1 = h_d1 - the controller's own arc
    return named


def sampled_parts(loop: CL.Loop) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix]:
    """(F_h, c, U) in error coordinates: the rates with U = U_HOLD held (the controller's states
    frozen), the controller's forward-Euler rate (its update adds T_c c), and the voltages it
    computes at xi (saturated when the parameters say so, as the step does)."""
    phi = _error_map(_sampled_named())
    Z_plant, Z_ctrl = sp.Matrix(sampled.ZOH_STATE), sp.Matrix(sampled.STATE)
    held = phi.jacobian(Z_plant) * sampled.held_loop(loop)
    jump = phi.jacobian(Z_ctrl) * sampled.rates(loop)
    y, _ = sampled.step(loop)
    U = sp.Matrix([y[sampled.OUTPUT_NAMES.index(n), 0] for n in ("U1", "U2")])
    psi = {**_representative(), sampled.ARC: sp.Integer(0)}  # the measured pose and q_ref(t_k) too
    return tuple(m.xreplace(psi) for m in (held, jump, U))  # type: ignore[return-value]
