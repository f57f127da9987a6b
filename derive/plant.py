"""The electrically driven differential-drive robot, from first principles, and as printed.

Both variants are described by the same set of matrices (M, C, A, S, B, J, F); the reduced and
integrated dynamics (30)-(35) are then built from whichever set is chosen, so the only difference
between "derived" and "printed" is where the matrices come from.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import sympy as sp

from derive import symbols as sym

q = sp.Matrix([sym.x, sym.y, sym.theta])
hdot = sp.Matrix([sym.v, sym.w])
current = sp.Matrix([sym.i1, sym.i2])
voltage = sp.Matrix([sym.U1, sym.U2])
tau_d = sp.Matrix([sym.td1, sym.td2, sym.td3])
tau_v = sp.Matrix([sym.tv1, sym.tv2])

# symbols for q', q'' when a matrix is stated for an arbitrary (not necessarily admissible) motion
qd = sp.Matrix(sp.symbols("xdot ydot thetadot", real=True))
qdd = sp.Matrix(sp.symbols("xddot yddot thetaddot", real=True))
LAMBDA = sp.Symbol("lambda", real=True)  # constraint force of (27)


def smooth_sign(z: sp.Expr, width: sp.Expr, held: sp.Expr | None = None) -> sp.Expr:
    """sign(z) when width == 0, tanh(z / width) otherwise (the option used by both sign terms).
    With `held`, that symbol stands for sign(z) (the value held over an integration step)."""
    return sp.Piecewise(
        (sp.sign(z) if held is None else held, sp.Eq(width, 0)), (sp.tanh(z / sp.Max(width, 1e-300)), True)
    )


def ddt(expr: sp.Matrix, coords: sp.Matrix, rates: sp.Matrix) -> sp.Matrix:
    """Total time derivative of expr(coords) along coords' = rates."""
    return (
        expr.jacobian(coords) * rates
        if expr.shape[1] == 1
        else sp.Matrix(expr.shape[0], expr.shape[1], lambda i, j: (sp.Matrix([expr[i, j]]).jacobian(coords) * rates)[0])
    )


def selection_matrix() -> sp.Matrix:
    """S(theta) of (9): q' = S h' for h' = [v, w] (5)-(8)."""
    c, si = sp.cos(sym.theta), sp.sin(sym.theta)
    return sp.Matrix([[c, 0], [si, 0], [0, 1]])


def lagrangian_inertia() -> tuple[sp.Matrix, sp.Matrix, sp.Expr]:
    """M(q) and C(q, q') of the rigid chassis from its kinetic energy.

    The centre of mass C is at distance d ahead of O_p; I_w is the yaw inertia about C.
    C is built from the Christoffel symbols of M, the choice that makes M' - 2C skew-symmetric.
    Returns (M, C, T) with T the kinetic energy in q, q'.
    """
    th = sym.theta
    xc_dot = qd[0] - sym.d * sp.sin(th) * qd[2]
    yc_dot = qd[1] + sym.d * sp.cos(th) * qd[2]
    kinetic = sp.Rational(1, 2) * sym.m_c * (xc_dot**2 + yc_dot**2) + sp.Rational(1, 2) * sym.I_w * qd[2] ** 2
    M = sp.hessian(kinetic, list(qd)).applyfunc(sp.simplify)
    n = 3
    C = sp.zeros(n, n)
    for k in range(n):
        for j in range(n):
            C[k, j] = sp.simplify(
                sum(
                    sp.Rational(1, 2)
                    * (sp.diff(M[k, j], q[i]) + sp.diff(M[k, i], q[j]) - sp.diff(M[i, j], q[k]))
                    * qd[i]
                    for i in range(n)
                )
            )
    return M, C, sp.expand(kinetic)


def lagrange_equations(kinetic: sp.Expr) -> sp.Matrix:
    """d/dt dT/dq' - dT/dq, for comparison with M q'' + C q'."""
    dT_dqd = sp.Matrix([sp.diff(kinetic, r) for r in qd])
    dT_dq = sp.Matrix([sp.diff(kinetic, c) for c in q])
    time_deriv = dT_dqd.jacobian(q) * qd + dT_dqd.jacobian(qd) * qdd
    return (time_deriv - dT_dq).applyfunc(sp.expand)


def wheel_geometry() -> tuple[sp.Matrix, sp.Matrix, sp.Matrix]:
    """A(q), B(q), J(q) from the wheel contact kinematics (1)-(7), wheel 1 = left, 2 = right.

    A: the lateral velocity of O_p is zero. B: the generalised force of the wheel torques by virtual
    work, B = (d phi'/d q')^T. J: q' = J phi' from (1)-(4) and (8).
    """
    th = sym.theta
    heading = qd[0] * sp.cos(th) + qd[1] * sp.sin(th)
    lateral = -qd[0] * sp.sin(th) + qd[1] * sp.cos(th)
    A = sp.Matrix([lateral]).jacobian(qd)
    # the left wheel sits at +b along the body y axis, the right wheel at -b
    phid = sp.Matrix([heading - sym.b * qd[2], heading + sym.b * qd[2]]) / sym.r_w
    B = phid.jacobian(qd).T
    pl, pr = sp.symbols("phidot_L phidot_R", real=True)
    v_of_phi = sym.r_w * (pr + pl) / 2  # (1)-(3)
    w_of_phi = sym.r_w * (pr - pl) / (2 * sym.b)  # (1), (2), (4)
    J = (selection_matrix() * sp.Matrix([v_of_phi, w_of_phi])).jacobian(sp.Matrix([pl, pr]))
    return A, B, J


def printed_matrices() -> dict[str, sp.Matrix]:
    """(67)-(73) exactly as printed (m_w read as m_c, the only mass of Table 1)."""
    th, m, dd = sym.theta, sym.m_c, sym.d
    c, si = sp.cos(th), sp.sin(th)
    return {
        "M": sp.Matrix([[m, 0, -m * dd * si], [0, m, m * dd * si], [-m * dd * si, m * dd * si, sym.I_w]]),
        "C": sp.Matrix([[0, 0, -m * dd * qd[2] * c], [0, 0, m * dd * qd[2] * c], [0, 0, 0]]),
        "B": sp.Matrix([[c, c], [si, si], [-sym.b, sym.b]]) / sym.r_w,
        "A": sp.Matrix([[-si, c, 0]]),
        "J": sym.r_w / 2 * sp.Matrix([[c, c], [si, si], [1 / sym.b, -1 / sym.b]]),
    }


# The friction vector stays an opaque symbol F = [F_x, F_y, F_theta] through the algebra (which
# then never has to simplify a sign function) and is replaced by the law (70) only on emission.
F_sym = sp.Matrix(sp.symbols("F_x F_y F_theta", real=True))


def heading_vector() -> sp.Matrix:
    """The unit vector along the robot's heading, in the world frame."""
    return sp.Matrix([sp.cos(sym.theta), sp.sin(sym.theta), 0])


def along_heading(rates: sp.Matrix) -> sp.Expr:
    """The component of a world-frame velocity q' along the heading (v for admissible motion)."""
    return heading_vector().dot(rates)


def friction_terms(rates: sp.Matrix) -> dict[str, sp.Matrix]:
    """Every resistive generalised force on the chassis, by name, as a function of q' (world frame).

    F of (27) is their sum. Each term gets its own dissipation row (F_k . q' >= 0) in
    VERIFICATION.md; a new resistive force of the model is one more entry here."""
    return {
        "viscous friction f_v q' of (70)": sym.f_v * rates,
        "Coulomb friction f_c sgn(q') of (70)": rates.applyfunc(lambda r: sym.f_c * smooth_sign(r, sym.eps_f)),
    }


def friction_law(rates: sp.Matrix) -> sp.Matrix:
    """F(q'): the sum of friction_terms (as printed, (70) is f_v q' + f_c sgn(q'))."""
    return sum(friction_terms(rates).values(), sp.zeros(3, 1))


def friction_substitution() -> dict[sp.Symbol, sp.Expr]:
    """F_sym -> (70) evaluated at the admissible rates q' = S h'."""
    return dict(zip(F_sym, friction_law(selection_matrix() * hdot)))


def pinv(mat: sp.Matrix) -> sp.Matrix:
    """Left pseudo-inverse (X^T X)^-1 X^T of a full-column-rank matrix."""
    return ((mat.T * mat).inv() * mat.T).applyfunc(sp.simplify)


@dataclass(frozen=True)
class Variant:
    """One consistent set of plant matrices and the reduced dynamics built from it."""

    name: str
    M: sp.Matrix
    C: sp.Matrix  # in terms of the generic rates qd
    A: sp.Matrix
    B: sp.Matrix
    J: sp.Matrix


@cache
def derived_variant() -> Variant:
    M, C, _ = lagrangian_inertia()
    A, B, J = wheel_geometry()
    return Variant("derived", M, C, A, B, J)


@cache
def printed_variant() -> Variant:
    p = printed_matrices()
    return Variant("printed", p["M"], p["C"], p["A"], p["B"], p["J"])


@dataclass(frozen=True)
class Reduced:
    """The terms of (31)-(33) along admissible motion q' = S h'."""

    S: sp.Matrix
    Sdot: sp.Matrix
    Bp: sp.Matrix  # B-dagger
    Jp: sp.Matrix  # J-dagger
    JpS_dot: sp.Matrix  # d(J-dagger)/dt S + J-dagger dS/dt
    M: sp.Matrix
    C: sp.Matrix  # with q' = S h' substituted
    F: sp.Matrix
    constraint_term: sp.Matrix  # B-dagger A^T lambda: zero when the projection eliminates lambda
    tau_R: sp.Matrix  # wheel torques from (31) as a function of h''
    rhs_mech: sp.Matrix  # D h'' = rhs_mech (32) with tau_R of (31) substituted
    D: sp.Matrix
    hddot: sp.Matrix  # solved accelerations
    idot: sp.Matrix  # (33) solved for the current derivative


def variants() -> tuple[Variant, Variant]:
    return derived_variant(), printed_variant()


_REDUCED: dict[int, tuple[Variant, Reduced]] = {}


def reduce(var: Variant) -> Reduced:
    """(30)-(33) for var, computed once per variant object (the reduction is the slow part)."""
    hit = _REDUCED.get(id(var))
    if hit is None or hit[0] is not var:
        hit = _REDUCED[id(var)] = (var, _reduce(var))
    return hit[1]


def _reduce(var: Variant) -> Reduced:
    """(30)-(33): substitute q' = S h' (8) and q'' = S h'' + S' h' (30), solve for h'', I'."""
    S = selection_matrix()
    qdot_adm = S * hdot
    sub = dict(zip(qd, qdot_adm))
    Sdot = ddt(S, q, qdot_adm)
    Bp, Jp = pinv(var.B), pinv(var.J)
    JpS_dot = (ddt(Jp, q, qdot_adm) * S + Jp * Sdot).applyfunc(sp.simplify)
    C = var.C.subs(sub)
    F = F_sym
    hdd = sp.Matrix([sym.vd, sym.wd])
    # the constraint force enters (31) as B-dagger A^T lambda; simplify it on its own so that its
    # elimination is exact (and checked) rather than hidden in the big expression
    constraint_term = (Bp * var.A.T).applyfunc(sp.simplify) * LAMBDA
    tau_R = Bp * (var.M * S * hdd + (var.M * Sdot + C * S) * hdot + F + tau_d) + constraint_term  # (31)
    inv_rg, Jm, Bm = 1 / sym.r_g, sym.J_m, sym.B_m
    motor_left = Jm * inv_rg * Jp * S * hdd + (Jm * inv_rg * JpS_dot + Bm * inv_rg * Jp * S) * hdot + sym.r_g * tau_R
    # (32): motor_left = K_m I; it is linear in h''
    D = motor_left.jacobian(hdd).applyfunc(sp.expand)
    rhs = (sym.K_m * current - motor_left.subs({sym.vd: 0, sym.wd: 0})).applyfunc(sp.expand)
    # the 2x2 inverse by its adjugate: exact, and cheap for SymPy (no simplification needed)
    hddot = D.adjugate() * rhs / D.det()
    idot = (voltage - sym.R_m * current - sym.K_b * inv_rg * Jp * S * hdot - tau_v) / sym.L_m  # (33)
    return Reduced(S, Sdot, Bp, Jp, JpS_dot, var.M, C, F, constraint_term, tau_R, rhs, D, hddot, idot)


def plant_rhs(red: Reduced) -> sp.Matrix:
    """x' for the plant state [x, y, theta, h1, v, w, i1, i2]."""
    qdot = red.S * hdot
    return sp.Matrix([*qdot, sym.v, *red.hddot, *red.idot])


def inverse_dynamics(red: Reduced) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix]:
    """(U, I, phi') that a motion (theta, h', h'') needs, undisturbed: I from (31)-(32), U from
    (33) with L I' left out (L/R is under a millisecond), phi' = J-dagger S h' (wheel speeds)."""
    hdd = sp.Matrix([sym.vd, sym.wd])
    motor_left = (
        sym.J_m / sym.r_g * red.Jp * red.S * hdd
        + (sym.J_m / sym.r_g * red.JpS_dot + sym.B_m / sym.r_g * red.Jp * red.S) * hdot
        + sym.r_g * red.tau_R.subs(LAMBDA, 0)
    )
    undisturbed = {**dict(zip(tau_d, [0, 0, 0])), **friction_substitution()}
    current = (motor_left / sym.K_m).subs(undisturbed)
    phidot = red.Jp * red.S * hdot
    U = sym.R_m * current + sym.K_b / sym.r_g * phidot
    return U, current, phidot


def lumped_H_derived(red: Reduced) -> sp.Matrix:
    """H of (34) derived: eliminate tau_R (31) and I (32) from (33), H := U - h''.

    Stated with h'' and I' as free symbols, like the printed (35)."""
    hdd = sp.Matrix([sym.vd, sym.wd])
    idt = sp.Matrix([sym.di1, sym.di2])
    motor_left = (
        sym.J_m / sym.r_g * red.Jp * red.S * hdd
        + (sym.J_m / sym.r_g * red.JpS_dot + sym.B_m / sym.r_g * red.Jp * red.S) * hdot
        + sym.r_g * red.tau_R
    )
    I_of = motor_left / sym.K_m  # (32) solved for I
    U_of = sym.L_m * idt + sym.R_m * I_of + sym.K_b / sym.r_g * red.Jp * red.S * hdot + tau_v  # (33)
    return (U_of - hdd).applyfunc(sp.expand)


def lumped_H_printed(red: Reduced) -> sp.Matrix:
    """H exactly as printed in (35) (identity of the right size; the paper says 3x3)."""
    hdd = sp.Matrix([sym.vd, sym.wd])
    idt = sp.Matrix([sym.di1, sym.di2])
    Jm, Bm, rg, RK = sym.J_m, sym.B_m, sym.r_g, sym.R_m / sym.K_m
    JpS = red.Jp * red.S
    term_v = RK * (Jm / rg * red.JpS_dot + Bm / rg * JpS + rg * red.Bp * (red.M * red.Sdot + red.C * red.S))
    term_emf = sym.K_b / rg * JpS  # printed as multiplying h'' -- kept as printed
    term_a = RK * (Jm / rg * JpS + rg * red.Bp * red.M * red.S) - sp.eye(2)
    rest = RK * rg * (red.constraint_term + red.Bp * (red.F + tau_d)) + sym.L_m * idt + tau_v
    return (term_v * hdot + term_emf * hdd + term_a * hdd + rest).applyfunc(sp.expand)
