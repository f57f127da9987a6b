"""The reference generator (reference.posture) against the reference robot (10) it replaces.

A robot's controller does not integrate the reference robot: it computes q_ref(t_k) from the
trajectory. These rows prove, on the SymPy expressions, that the closed forms are the solutions
of (10) from q_ref(0); loop_checks.generator_rows proves the same on the emitted function.
"""

from __future__ import annotations

import sympy as sp

from derive import reference as R
from derive import symbols as sym
from derive.verification import HOLDS, Row, is_zero


def _follows_10(q: sp.Matrix, v: sp.Expr, w: sp.Expr) -> sp.Matrix:
    return q.diff(sym.t) - sp.Matrix([v * sp.cos(q[2]), v * sp.sin(q[2]), w])


def generator_rows() -> list[Row]:
    rows = []
    # circle and line: the closed form with sin(u)/u, its start, and the series branch of sinc
    u = sp.Symbol("u", real=True)
    q = R.constant_speed_posture(sinc_of=lambda a: sp.sin(a) / a)
    ok1, m1 = is_zero(_follows_10(q, sym.v_const, sym.w_const), seed=11)
    start = sp.Matrix([sp.limit(e, sym.t, 0) for e in q])
    ok2, _ = is_zero(start - R.START, seed=12)
    series = sp.series(sp.sin(u) / u, u, 0, 4).removeO()
    ok3 = sp.simplify(series - R.sinc(u).args[0][0]) == 0
    rows.append(
        Row(
            "(10)",
            "[reference generator, circle and line] q_ref(t) = q_ref(0) + v t sinc(w t / 2) [cos, sin](theta_ref(0) + w t / 2), "
            f"theta_ref(0) + w t solves (10) with v_ref, w_ref constant [{m1}], starts at q_ref(0), and sinc's branch "
            f"below |u| = {R.SINC_SERIES_BELOW:g} is its Taylor polynomial 1 - u^2/6",
            HOLDS if ok1 and ok2 and ok3 else "FAILS",
        )
    )
    # a path: the figure-eight in closed form, the heading atan2(y', x') unwrapped next to any
    # earlier heading (its derivative does not depend on the branch)
    D = R.lemniscate_derivatives()
    r = R.path_speeds(D)
    q = R.path_posture().subs({**dict(zip(R.D_DATA, [0] * 6)), **dict(zip(R.P_DATA, [0, 0]))})
    ok1, m1 = is_zero(_follows_10(q, r[0], r[1]), seed=13)
    at0 = q.subs(sym.t, 0).subs(R.HEADING_BEFORE, sp.atan2(R.B, R.A))
    ok2, _ = is_zero(at0 - sp.Matrix([R.START[0], R.START[1], sp.atan2(R.B, R.A)]), seed=14)
    rows.append(
        Row(
            "(10)",
            "[reference generator, paths] q_ref(t) = q_ref(0) + p(t) - p(0), theta_ref = atan2(y', x') unwrapped "
            f"next to the last heading, solves (10) with the path's v_ref, w_ref (12), on the figure-eight [{m1}], "
            "and starts at q_ref(0) with theta_ref(0) = atan2(B, A); for a spline P_DATA and D_DATA are the "
            "same spline's position and derivatives (the runtime's test_reference_generator checks that pairing)",
            HOLDS if ok1 and ok2 else "FAILS",
        )
    )
    return rows
