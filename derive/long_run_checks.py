"""What lets the exported step run for hours in single precision (issue 32), proved on SymPy.

A float holds 24 bits: after 8 h at 0.2 m/s the arc h1 is 5.8 km and its ulp 0.5 mm, more than
a 1 ms step's 0.2 mm, so the Euler sums stall; the clock t and the headings grow the same way. The
export keeps every growing quantity bounded instead, and these rows prove that doing so changes
nothing in exact arithmetic:

- the arc: the step's outputs depend on h_d1 and h1_odo only through h_d1 - h1_odo, and both
  advance by their own increments, so both may be lowered by any common c (the export lowers them
  by h1_odo after every step);
- the headings: the outputs are unchanged, and the next h_d2 rises by 2 pi, when h_d2, theta and
  theta_ref all rise by 2 pi (the export keeps them within (-pi, pi] by whole turns);
- the clock: q_ref and the reference speeds are periodic in the period 2 pi / nu of reference.frequency()
  (the heading rising by 2 pi sign(w) a turn), so the export keeps t within [0, P).
"""

from __future__ import annotations

import sympy as sp

from derive import reference as R
from derive import sampled
from derive import symbols as sym
from derive.verification import HOLDS, Row, is_zero


def _at(name: str) -> sp.Symbol:
    return sampled.STATE[sampled.STATE_NAMES.index(name)]


def arc_row(U: sp.Matrix, nxt: sp.Matrix) -> Row:
    """U and xc_next with h_d1 = h1_odo + delta: U free of h1_odo, xc_next less h1_odo on the two arc
    rows free of it (xreplace: the cancellation is SymPy's automatic one, exact)."""
    arc, delta = sampled.ARC, sp.Symbol("delta_arc", real=True)
    moved = {_at("h_d1"): arc + delta}
    shifted = [
        n - (arc if name in ("h_d1", "h1_odo") else 0) for n, name in zip(nxt.xreplace(moved), sampled.STATE_NAMES)
    ]
    bad = [str(e) for e, name in zip((*U.xreplace(moved), *shifted), (*sampled.OUTPUT_NAMES, *sampled.STATE_NAMES))
           if arc in sp.sympify(e).free_symbols]  # fmt: skip
    return Row(
        "(22)",
        "[long runs] the controller step reads the arc only as h_d1 - h1_odo: its outputs, and its next "
        "state less h1_odo on h_d1 and h1_odo, are free of h1_odo when h_d1 = h1_odo + delta (the export "
        "lowers both by h1_odo after every step)" + (f"; not: {', '.join(bad[:3])}" if bad else ""),
        HOLDS if not bad else "FAILS",
    )


def heading_row(U: sp.Matrix, nxt: sp.Matrix) -> Row:
    """U unchanged and xc_next raised by 2 pi on h_d2 when h_d2, theta and theta_ref rise by 2 pi."""
    turn = {_at("h_d2"): _at("h_d2") + 2 * sp.pi, sym.theta: sym.theta + 2 * sp.pi, sym.th_r: sym.th_r + 2 * sp.pi}
    rise = sp.Matrix([2 * sp.pi if name == "h_d2" else 0 for name in sampled.STATE_NAMES])
    diff = sp.Matrix([*(U.xreplace(turn) - U), *(nxt.xreplace(turn) - nxt - rise)])
    ok = all(e == 0 or is_zero(e, seed=31)[0] for e in diff)
    return Row(
        "(22)",
        "[long runs] the controller step is 2 pi periodic in the headings: raising h_d2, theta and "
        "theta_ref by 2 pi leaves its outputs and raises only the next h_d2, by 2 pi (the export keeps "
        "them within (-pi, pi] by whole turns)",
        HOLDS if ok else "FAILS",
    )


def clock_rows() -> list[Row]:
    """q_ref and the reference speeds are periodic in reference.period(), on each closed form."""
    nu = R.frequency()
    const_P, eight_P = 2 * sp.pi / nu.args[1][0], 2 * sp.pi / nu.args[0][0]
    q = R.constant_speed_posture(sinc_of=lambda a: sp.sin(a) / a)
    turn = sp.Matrix([0, 0, 2 * sp.pi * sp.sign(sym.w_const)])
    ok1, m1 = is_zero(q.subs(sym.t, sym.t + const_P) - q - turn, seed=32)
    D, p = R.lemniscate_derivatives(), R.lemniscate()
    ok2, m2 = is_zero(sp.Matrix([*D, *p]).subs(sym.t, sym.t + eight_P) - sp.Matrix([*D, *p]), seed=33)
    const_speeds = R.reference_values().subs(R.path_on, 0)
    ok3 = sym.t not in const_speeds.free_symbols
    return [
        Row(
            "(10)",
            f"[long runs] the circle's q_ref(t) of the generator is periodic in P = 2 pi / |w_ref|: "
            f"q_ref(t + P) = q_ref(t) + [0, 0, 2 pi sign(w_ref)] [{m1}], and its reference speeds do not depend on t",
            HOLDS if ok1 and ok3 else "FAILS",
        ),
        Row(
            "(10)",
            f"[long runs] the figure-eight's position and path derivatives are periodic in P = 2 pi / |Omega| [{m2}] "
            "(its heading is atan2(y', x') next to the last one, and its speeds are functions of D)",
            HOLDS if ok2 else "FAILS",
        ),
    ]


def time_row(U: sp.Matrix, nxt: sp.Matrix) -> Row:
    """With e0 = 0 the step reads t only through the reference speeds (bound to reference_values,
    periodic by clock_rows); with e0 != 0 it reads e0 t, so sampled.clock_frequency() is 0 there."""
    still = dict.fromkeys(sym.e0, 0)
    free = sym.t not in (U.free_symbols | nxt.free_symbols) or sym.t not in (
        U.xreplace(still).free_symbols | nxt.xreplace(still).free_symbols
    )
    reads = sym.t in (U.free_symbols | nxt.free_symbols)
    period_zero = sampled.clock_frequency().subs({sym.e0[0]: sp.Rational(1, 3)}) == 0
    ok = free and (not reads or period_zero)
    return Row(
        "(41)",
        "[long runs] the controller step reads t only through the expansion point e0 t of (41) (and the "
        "reference speeds): with e0 = 0 its outputs and next state are free of t, so its clock may be kept "
        "within one period of the reference; with e0 != 0 the clock's frequency is 0 (no period)",
        HOLDS if ok else "FAILS",
    )


def long_run_rows(loop) -> list[Row]:
    U, nxt = sampled.step(loop)
    return [arc_row(U, nxt), heading_row(U, nxt), time_row(U, nxt), *clock_rows()]
