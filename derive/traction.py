"""What rolling without slip asks of the ground (issue 31): the contact forces of the constraint (27).

The analytic plant assumes the wheels roll without slipping, A(q) q' = 0 with h' = [v, w] free.
That holds only while the ground can transmit the forces the motion needs. Per driven wheel
(1 = left at +b, 2 = right at -b on the axle):

- longitudinal: F_x,i = tau_i / r_w (the wheel is massless in (27): its torque balance);
- lateral: the constraint force lambda of (27) is the ground's lateral pull on the axle line,
  F_lat = -lambda (both wheels sit on that line, so (27) fixes only their sum); it is shared in
  proportion to the wheels' normal forces (the split that makes both wheels equally close to
  sliding, as a friction-limited pair settles);
- normal: the chassis does not pitch or roll, so gravity and the inertial force m a_C at the
  height h_c of the centre of mass C rest on the two wheels and the front castor at x_castor
  (a free-swivelling castor: normal force only; the rear castor of the MuJoCo model is a tip guard
  that touches only when the front lifts).

mu_required is the largest wheel ratio |(F_x,i, F_lat,i)| / N_i: the Coulomb coefficient below
which the ground cannot hold the motion (capped at MU_CAP; a wheel whose N_i < 0 would lift, and
the robot tip over sideways: b is small against h_c). F (70) and tau_d (74) act at O_p on the ground (their
pitch and roll moments are left out: at their heights they would shift N by under 2 %).
traction_rows checks all of it against the Newton-Euler equations of the chassis in 3D.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from derive import plant as P
from derive import symbols as sym
from derive.parameters import symbol
from derive.verification import HOLDS, Row, is_zero

mu, g = symbol("mu"), symbol("g")
x_castor, h_c = symbol("x_castor"), symbol("h_c")
LIFT_FLOOR = sp.Rational(1, 1000)  # a wheel's normal force is floored at this fraction of the weight
MU_CAP = 10  # mu_required above this is reported as this: no ground holds it (a wheel near lift-off)
NAMES = ("F_x1", "F_x2", "F_lat", "N1", "N2", "N_castor", "mu_required")


@dataclass(frozen=True)
class Contact:
    """The ground's forces on the robot (body frame: x ahead, y to the left, z up)."""

    F_x: sp.Matrix  # longitudinal, wheel 1, 2
    F_lat: sp.Expr  # lateral, both wheels together
    N: sp.Matrix  # normal, wheel 1, 2
    N_castor: sp.Expr
    mu_required: sp.Expr

    def as_column(self) -> sp.Matrix:
        return sp.Matrix([*self.F_x, self.F_lat, *self.N, self.N_castor, self.mu_required])


def centre_acceleration() -> sp.Matrix:
    """a_C along the heading and to the left, for admissible motion, as (27)'s kinematics give it."""
    return sp.Matrix([sym.vd - sym.d * sym.w**2, sym.v * sym.w + sym.d * sym.wd])


def contact(var: P.Variant, hddot: sp.Matrix, tau: sp.Matrix, external: sp.Matrix) -> Contact:
    """The contact forces of a motion (theta, h', h'') driven by the wheel torques tau, with
    `external` = F + tau_d of (27) (generalised, world frame)."""
    red = P.reduce(var)
    qdot = red.S * P.hdot
    qddot = red.S * hddot + red.Sdot * P.hdot
    # (27) along A: A^T lambda = B tau - M q'' - C q' - F - tau_d, and A B = 0
    lam = (var.A * (var.B * tau - red.M * qddot - red.C * qdot - external))[0] / (var.A * var.A.T)[0]
    a_x, a_y = centre_acceleration().subs({sym.vd: hddot[0], sym.wd: hddot[1]})
    weight = sym.m_c * g
    N_castor = sym.m_c * (g * sym.d - h_c * a_x) / x_castor  # pitch about the axle line
    N_sum = weight - N_castor
    N_diff = -h_c * sym.m_c * a_y / sym.b  # roll: N1 - N2
    N = sp.Matrix([(N_sum + N_diff) / 2, (N_sum - N_diff) / 2])
    F_x = tau / sym.r_w
    F_lat = -lam
    # Max and Min unevaluated: SymPy would compare these large expressions term by term
    ratios = [
        sp.sqrt(F_x[i] ** 2 + (F_lat * N[i] / N_sum) ** 2) / sp.Max(N[i], LIFT_FLOOR * weight, evaluate=False)
        for i in range(2)
    ]
    return Contact(F_x, F_lat, N, N_castor, sp.Min(sp.Max(*ratios, evaluate=False), MU_CAP, evaluate=False))


def along_loop(var: P.Variant, hddot: sp.Matrix, tau: sp.Matrix, tau_d: sp.Matrix) -> Contact:
    """contact() along a loop's plant: its h'' and wheel torques tau (31) as the loop has them,
    friction (70) at the admissible rates and the loop's tau_d (74)."""
    external = (P.F_sym + tau_d).subs(P.friction_substitution())
    return contact(var, hddot, tau, external)


# ---------------------------------------------------------------- gate rows


def newton_euler_residuals(var: P.Variant, c: Contact | None = None) -> tuple[sp.Matrix, sp.Matrix]:
    """(force, moment about C) residuals of the chassis' Newton-Euler equations in 3D with the
    contact forces of (31) and (27) at free h'': zero when the contact forces are right.

    Built independently of contact(): every force at its point, moments by cross products, a_C by
    differentiating the world position of C twice along the motion and turning it into the body frame."""
    hdd = sp.Matrix([sym.vd, sym.wd])
    red = P.reduce(var)
    if c is None:
        c = contact(var, hdd, red.tau_R.subs(P.LAMBDA, 0), P.F_sym + P.tau_d)
    th = sym.theta
    rot = sp.Matrix([[sp.cos(th), sp.sin(th), 0], [-sp.sin(th), sp.cos(th), 0], [0, 0, 1]])  # world -> body
    # the world position of C, differentiated twice along q' = S h', h'' free
    pos_C = sp.Matrix([sym.x + sym.d * sp.cos(th), sym.y + sym.d * sp.sin(th), 0])
    state, rates = sp.Matrix([sym.x, sym.y, th, sym.v, sym.w]), sp.Matrix([*red.S * P.hdot, *hdd])
    vel = pos_C.jacobian(state) * rates
    acc = rot * (vel.jacobian(state) * rates)
    ext = P.F_sym + P.tau_d
    ext_body = rot * sp.Matrix([ext[0], ext[1], 0])
    share = [c.N[i] / (c.N[0] + c.N[1]) for i in range(2)]
    forces = [  # (point relative to O_p on the ground, force on the robot)
        (sp.Matrix([0, sym.b, 0]), sp.Matrix([c.F_x[0], c.F_lat * share[0], c.N[0]])),
        (sp.Matrix([0, -sym.b, 0]), sp.Matrix([c.F_x[1], c.F_lat * share[1], c.N[1]])),
        (sp.Matrix([x_castor, 0, 0]), sp.Matrix([0, 0, c.N_castor])),
        (sp.Matrix([sym.d, 0, h_c]), sp.Matrix([0, 0, -sym.m_c * g])),
        (sp.zeros(3, 1), -ext_body),
    ]
    total = sum((f for _, f in forces), sp.zeros(3, 1))
    C_point = sp.Matrix([sym.d, 0, h_c])
    moment = sum(((r - C_point).cross(f) for r, f in forces), sp.zeros(3, 1)) + sp.Matrix([0, 0, -ext[2]])
    return total - sym.m_c * acc, moment - sp.Matrix([0, 0, sym.I_w * sym.wd])


def traction_rows(var: P.Variant | None = None) -> list[Row]:
    """The contact forces against Newton-Euler: force balance (x, y, z) and moment balance about C
    (roll, pitch, yaw), each at free h'' with F and tau_d as symbols."""
    var = var or P.derived_variant()
    force, moment = newton_euler_residuals(var)
    rows = []
    for label, res, what in (
        ("force", force, ("m a_C = the wheels' F_x = tau_R/r_w (31), the lateral -lambda (27), the normal forces, "
                          "gravity and -(F + tau_d)")),
        ("moment", moment, "their moments about C = I_w w' e_z (no pitch or roll)"),
    ):  # fmt: skip
        ok, m = is_zero(res)
        rows.append(
            Row(
                "(27)",
                f"[{var.name} plant] contact forces, Newton-Euler {label}: {what} [{m}]",
                HOLDS if ok else "FAILS",
                "",
                "" if ok else f"residual {[sp.count_ops(e) for e in res]} (operation counts)",
                ""
                if ok
                else "the printed M (67) is not the inertia of a rigid chassis, so the printed loop's contact "
                "forces and mu_required are not a body's: judge traction on the derived plant"
                if var.name == "printed"
                else "the traction check (mu_required) would judge a motion by wrong contact forces",
            )
        )
    return rows
