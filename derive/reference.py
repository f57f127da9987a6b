"""The reference robot's speeds v_ref(t), w_ref(t) and their derivatives, for every trajectory shape.

Circle and line: the constant speeds of (10)-(12). Any path p(t) = [x(t), y(t)] (the figure-eight
in closed form, waypoints and logged trajectories as quintic splines): the reference robot that
follows it has theta_ref = atan2(y', x'), v_ref = |p'|, w_ref = (x' y'' - y' x'') / |p'|^2, and
their time derivatives, derived here from x(t), y(t) and expressed in the path derivatives
D = [x', y', x'', y'', x''', y''']. D is the closed-form figure-eight plus the data input D_DATA,
which the compiled driver evaluates from the spline (its own exact derivatives) at every stage.
"""

from __future__ import annotations

from functools import cache

import sympy as sp

from derive import symbols as sym
from derive.parameters import symbol

D_NAMES = ("xdot_p", "ydot_p", "xddot_p", "yddot_p", "xdddot_p", "ydddot_p")
D_DATA = sp.Matrix(sp.symbols(" ".join(D_NAMES), real=True))  # a spline's derivatives at time t
path_on = symbol("path_on")
A, B, Omega = symbol("A"), symbol("B"), symbol("Omega")


@cache
def _speeds_in_D() -> sp.ImmutableMatrix:
    """[v, w, v', w'] derived from x(t), y(t), written in the path derivatives D_DATA (derived once)."""
    X, Y = sp.Function("x_p")(sym.t), sp.Function("y_p")(sym.t)
    derivs = [X.diff(sym.t, k) for k in (1, 2, 3)] + [Y.diff(sym.t, k) for k in (1, 2, 3)]
    order = (0, 3, 1, 4, 2, 5)  # D order: first, then second, then third derivatives of x and y
    to_D = {derivs[order[i]]: sym for i, sym in enumerate(D_DATA)}
    xd, yd = X.diff(sym.t), Y.diff(sym.t)
    v = sp.sqrt(xd**2 + yd**2)
    w = (xd * Y.diff(sym.t, 2) - yd * X.diff(sym.t, 2)) / (xd**2 + yd**2)
    out = sp.Matrix([v, w, v.diff(sym.t), w.diff(sym.t)])
    # replace the highest derivatives first, so that x'' is not read as (x')'
    for k in (3, 2, 1):
        out = out.subs({d: sym for d, sym in to_D.items() if d.derivative_count == k})
    return sp.ImmutableMatrix(out.applyfunc(sp.simplify))


def path_speeds(D: sp.Matrix | None = None) -> sp.Matrix:
    """[v, w, v', w'] of the reference robot that follows x(t), y(t), in terms of D (D_DATA if None)."""
    out = sp.Matrix(_speeds_in_D())
    return out if D is None else out.subs(dict(zip(D_DATA, D)))


def lemniscate() -> sp.Matrix:
    """[x(t) - cx, y(t) - cy] of the figure-eight (Gerono): x = cx + A sin(W t), y = cy + B sin(W t) cos(W t)."""
    return sp.Matrix([A * sp.sin(Omega * sym.t), B * sp.sin(Omega * sym.t) * sp.cos(Omega * sym.t)])


def lemniscate_derivatives() -> sp.Matrix:
    p = lemniscate()
    return sp.Matrix([p[i].diff(sym.t, k) for k in (1, 2, 3) for i in (0, 1)])


@cache
def reference_values() -> sp.ImmutableMatrix:
    """[v_ref, w_ref, v_ref', w_ref'] at time t: the constant speeds unless path_on, else the path's."""
    D = lemniscate_derivatives() + D_DATA  # A = B = 0 for data shapes, D_DATA = 0 for the figure-eight
    path = path_speeds(D)
    const = sp.Matrix([sym.v_const, sym.w_const, 0, 0])
    return sp.ImmutableMatrix(
        [sp.Piecewise((pv, path_on > sp.Rational(1, 2)), (cv, True)) for pv, cv in zip(path, const)]
    )


def bindings() -> dict[sp.Symbol, sp.Expr]:
    """v_ref, w_ref, v_ref', w_ref' -> their values at t: bound on emission (never substituted into
    the SymPy loop, whose other Piecewise conditions would multiply)."""
    return dict(zip(sym.REF_VALUES, reference_values()))


def free_symbols() -> set[sp.Symbol]:
    """The parameters the reference values depend on."""
    return set().union(*(e.free_symbols for e in reference_values())) - {sym.t, *D_DATA}


# --- the reference generator: q_ref(t_k) as a robot's controller computes it (the export, the sampled loops)

START = sp.Matrix(sp.symbols("x_ref0 y_ref0 theta_ref0", real=True))  # q_ref(0): the trajectory's start
HEADING_BEFORE = sp.Symbol("theta_ref_prev", real=True)  # the generator's last heading: it unwraps atan2
P_NAMES = ("x_p", "y_p")
P_DATA = sp.Matrix(sp.symbols(" ".join(P_NAMES), real=True))  # a spline's position at t less its start
SINC_SERIES_BELOW = 1e-4  # |u| below which sin(u)/u is 1 - u^2/6 (error u^4/120 < 1e-17)


def sinc(u: sp.Expr) -> sp.Expr:
    return sp.Piecewise((1 - u**2 / 6, sp.Abs(u) < SINC_SERIES_BELOW), (sp.sin(u) / u, True))


def constant_speed_posture(sinc_of=sinc) -> sp.Matrix:
    """(10) integrated in closed form from START with v_const, w_const: the arc's chord, written
    through sinc(w t / 2) so that the line (w = 0) is the same expression, with no 0/0."""
    u = sym.w_const * sym.t / 2
    chord = sym.v_const * sym.t * sinc_of(u)
    return sp.Matrix([START[0] + chord * sp.cos(START[2] + u), START[1] + chord * sp.sin(START[2] + u),
                      START[2] + 2 * u])  # fmt: skip


def path_posture() -> sp.Matrix:
    """A path p(t) = START + figure-eight + P_DATA, heading atan2(y', x') unwrapped next to the
    generator's last heading: the last heading plus the angle of p' turned back by it, which lies in
    (-pi, pi] (one atan2, no wrap; the step's own turn, |w_ref| T_c, is far below pi)."""
    D = lemniscate_derivatives() + D_DATA
    c, s = sp.cos(HEADING_BEFORE), sp.sin(HEADING_BEFORE)
    turn = sp.atan2(D[1] * c - D[0] * s, D[0] * c + D[1] * s)
    p = lemniscate()
    return sp.Matrix([START[0] + p[0] + P_DATA[0], START[1] + p[1] + P_DATA[1], HEADING_BEFORE + turn])


def posture() -> sp.Matrix:
    """q_ref(t): the constant speeds' closed form unless path_on, else the path's."""
    const, path = constant_speed_posture(), path_posture()
    return sp.Matrix([sp.Piecewise((pv, path_on > sp.Rational(1, 2)), (cv, True)) for pv, cv in zip(path, const)])


def frequency() -> sp.Expr:
    """The angular frequency nu of a trajectory in closed form, whose period is 2 pi / nu: |w| for
    the constant speeds (a line's is 0: no period) and |Omega| for the figure-eight. The export's
    step keeps its clock within one period, so that float time stays exact for hours;
    long_run_checks proves q_ref and the reference speeds periodic in it. (A path given as data has
    none: the caller ignores this.)"""
    return sp.Piecewise((sp.Abs(Omega), path_on > sp.Rational(1, 2)), (sp.Abs(sym.w_const), True))
