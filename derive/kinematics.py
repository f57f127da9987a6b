"""Posture error (13)-(17), its dynamics (18)-(21), the Kanayama law (22) and V_k (24)."""

from __future__ import annotations

import functools

import sympy as sp

from derive import symbols as sym
from derive.plant import hdot, q

q_ref = sp.Matrix([sym.x_r, sym.y_r, sym.th_r])
ep = sp.Matrix(sp.symbols("e_p1 e_p2 e_p3", real=True))  # posture error as free symbols


def rotation(th: sp.Expr) -> sp.Matrix:
    """The matrix of (17)."""
    return sp.Matrix([[sp.cos(th), sp.sin(th), 0], [-sp.sin(th), sp.cos(th), 0], [0, 0, 1]])


def posture_error() -> sp.Matrix:
    """E_p = R(theta) (q_ref - q), (13)-(17), as a function of q and q_ref."""
    return rotation(sym.theta) * (q_ref - q)


def posture_error_rates(v: sp.Expr, w: sp.Expr) -> sp.Matrix:
    """(18)-(20) derived: d/dt of (17) with q' = S(theta)[v, w] and q_ref' = S(theta_ref)[v_r, w_r].

    Returned in terms of the error symbols ep (the substitution is exact, see check (21))."""
    return _posture_error_rates(v, w).copy()  # a copy: callers may change their Matrix


@functools.cache  # the laws and checks ask for it eleven times, with two (v, w) pairs
def _posture_error_rates(v: sp.Expr, w: sp.Expr) -> sp.Matrix:
    qdot = sp.Matrix([v * sp.cos(sym.theta), v * sp.sin(sym.theta), w])
    qrdot = sp.Matrix([sym.v_ref * sp.cos(sym.th_r), sym.v_ref * sp.sin(sym.th_r), sym.w_ref])
    E = posture_error()
    Edot = E.jacobian(q) * qdot + E.jacobian(q_ref) * qrdot
    return express_in_errors(Edot)


def express_in_errors(expr: sp.Matrix) -> sp.Matrix:
    """Rewrite an expression of (q, q_ref) in terms of e_p (possible for the error dynamics)."""
    # q_ref from the errors: q_ref = q + R(theta)^T e_p
    back = q + rotation(sym.theta).T * ep
    sub = {sym.x_r: back[0], sym.y_r: back[1], sym.th_r: back[2]}
    return expr.subs(sub).applyfunc(lambda e: sp.simplify(sp.expand_trig(sp.expand(e))))


def printed_error_rates(vc: sp.Expr, wc: sp.Expr) -> sp.Matrix:
    """(18)-(20) as printed."""
    e1, e2, e3 = ep
    return sp.Matrix([-vc + wc * e2 + sym.v_ref * sp.cos(e3), -wc * e1 + sym.v_ref * sp.sin(e3), -wc + sym.w_ref])


def kinematic_law(e: sp.Matrix = ep) -> sp.Matrix:
    """h_d' = [v_c, w_c] of (22)."""
    return sp.Matrix(
        [sym.v_ref * sp.cos(e[2]) + sym.k_a * e[0], sym.w_ref + sym.v_ref * (sym.k_b * e[1] + sym.k_c * sp.sin(e[2]))]
    )


def printed_closed_loop() -> sp.Matrix:
    """(23) as printed."""
    e1, e2, e3 = ep
    vr, wr, ka, kb, kc = sym.v_ref, sym.w_ref, sym.k_a, sym.k_b, sym.k_c
    return sp.Matrix(
        [
            -ka * e1 + wr * e2 + vr * (kb * e2**2 + kc * e2 * sp.sin(e3)),
            -wr * e1 - vr * (kb * e1 * e2 + kc * e1 * sp.sin(e3)) + vr * sp.sin(e3),
            -vr * (kb * e2 + kc * sp.sin(e3)),
        ]
    )


def lyapunov_k() -> sp.Expr:
    """V_k of (24)."""
    return ep[0] ** 2 / 2 + ep[1] ** 2 / 2 + (1 - sp.cos(ep[2])) / sym.k_b


def lyapunov_k_rate(e_rates: sp.Matrix) -> sp.Expr:
    """(25): V_k' along the given error rates."""
    return sp.expand(sp.Matrix([lyapunov_k()]).jacobian(ep).dot(e_rates))


def printed_Vk_rate() -> sp.Expr:
    """(26) as printed."""
    return -sym.k_a * ep[0] ** 2 - sym.k_c / sym.k_b * sp.sin(ep[2]) ** 2


def desired_acceleration(law: sp.Matrix | None = None) -> sp.Matrix:
    """h_d'' = d/dt (22) along the REAL robot's motion (v, w), never by finite differences.

    v_ref(t), w_ref(t) vary in time: their rates v_ref', w_ref' enter through the explicit terms."""
    law = kinematic_law() if law is None else law
    ref = sp.Matrix([sym.v_ref, sym.w_ref])
    ref_rates = sp.Matrix([sym.vdot_ref, sym.wdot_ref])
    return (law.jacobian(ep) * posture_error_rates(hdot[0], hdot[1]) + law.jacobian(ref) * ref_rates).applyfunc(
        sp.expand
    )
