"""Every identity the paper states, proved (or refuted) by the derivation.

Each check returns a Row; `all_rows()` is what `nox -s derive` writes to generated/VERIFICATION.md.
A check decides with SymPy (simplification to 0) and, where simplification is inconclusive, at
seeded random points; the method used is recorded in the row.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import sympy as sp

from derive import kinematics as K
from derive import plant as P
from derive import sab
from derive import symbols as sym
from derive.verification import (  # noqa: F401  (re-exported: the checks' vocabulary)
    CONDITIONAL,
    HOLDS,
    MISPRINT,
    TEX_LIMIT,
    Row,
    _fmt,
    _points,
    compare,
    is_zero,
    simplest,
    tex,
)

# ---------------------------------------------------------------- kinematics


def kinematic_rows() -> list[Row]:
    vc, wc = sp.symbols("v_c w_c", real=True)
    rows = []
    A = P.wheel_geometry()[0]
    S = P.selection_matrix()
    ok, m = is_zero(A * S)
    rows.append(
        Row("(9)", f"A(q) S(theta) = 0: S spans the null space of the constraint (72) [{m}]", HOLDS if ok else MISPRINT)
    )
    e_printed = sp.Matrix(
        [
            (sym.x_r - sym.x) * sp.cos(sym.theta) + (sym.y_r - sym.y) * sp.sin(sym.theta),
            -(sym.x_r - sym.x) * sp.sin(sym.theta) + (sym.y_r - sym.y) * sp.cos(sym.theta),
            sym.th_r - sym.theta,
        ]
    )
    rows.append(compare("(17)", "matrix form (17) equals (14)-(16)", e_printed, K.posture_error(), ""))
    rows.append(
        compare(
            "(21)",
            "(18)-(21): time derivative of (17) along q' = S h', q_ref' = S(theta_ref) h_ref'",
            K.printed_error_rates(vc, wc),
            K.posture_error_rates(vc, wc),
            "the error dynamics used by the kinematic design would be wrong",
        )
    )
    law = K.kinematic_law()
    closed = K.posture_error_rates(law[0], law[1])
    rows.append(compare("(23)", "(22) substituted into (21)", K.printed_closed_loop(), closed, "closed loop differs"))
    Vk_rate = K.lyapunov_k_rate(closed)
    printed_25 = K.ep[0] * closed[0] + K.ep[1] * closed[1] + closed[2] * sp.sin(K.ep[2]) / sym.k_b
    rows.append(compare("(25)", "derivative of V_k (24)", printed_25, Vk_rate, ""))
    derived_26 = -sym.k_a * K.ep[0] ** 2 - sym.v_ref * sym.k_c / sym.k_b * sp.sin(K.ep[2]) ** 2
    r = compare(
        "(26)",
        "V_k' along the closed loop (23)",
        K.printed_Vk_rate(),
        Vk_rate,
        "the sin^2 term carries the factor v_ref: V_k' <= 0 holds only for v_ref >= 0 "
        "(true for the paper's 0.2 m/s), and the printed rate overstates that term 1/v_ref = 5 times",
    )
    ok, m = is_zero(Vk_rate - derived_26)
    rows.append(r if ok else Row("(26)", "derivation inconsistent", "ERROR"))
    return rows


# ---------------------------------------------------------------- plant


def _nonadmissible_C_rows(var_p: P.Variant, var_d: P.Variant) -> list[Row]:
    rows = [
        compare(
            "(67)",
            "inertia matrix M(q) against the Hessian of the chassis kinetic energy (I_w about C)",
            var_p.M,
            var_d.M,
            "M[1,2] should be m d cos(theta) (printed sin), and M[2,2] is I_w + m d^2 when I_w is the "
            "yaw inertia about C. The printed M is not the inertia of any rigid chassis; the "
            "'printed' plant variant uses it as printed",
        ),
        compare(
            "(68)",
            "Coriolis matrix C(q, q') against the Christoffel symbols of M",
            var_p.C,
            var_d.C,
            "C[1,2] should be -m d theta' sin(theta) (printed +m d theta' cos(theta)); the printed C "
            "is consistent with the printed M, not with the body",
        ),
    ]
    return rows


def plant_rows() -> list[Row]:
    var_d, var_p = P.derived_variant(), P.printed_variant()
    rows: list[Row] = []
    M, C, T = P.lagrangian_inertia()
    ok, m = is_zero(P.lagrange_equations(T) - (M * P.qdd + C * P.qd))
    rows.append(
        Row(
            "(27)",
            f"M q'' + C q' equals Lagrange's equations of the chassis kinetic energy [{m}]",
            HOLDS if ok else "FAILS",
        )
    )
    rows += _nonadmissible_C_rows(var_p, var_d)
    rows.append(Row("(69)", "G(q) = 0: the motion is planar, the potential energy is constant", HOLDS))
    rows.append(
        compare(
            "(71)", "input matrix B(q) by virtual work of the wheel torques (1 = left, 2 = right)", var_p.B, var_d.B, ""
        )
    )
    rows.append(compare("(72)", "constraint A(q): zero lateral velocity of O_p", var_p.A, var_d.A, ""))
    rows.append(
        compare(
            "(73)",
            "wheel Jacobian J(q) from (1)-(4), (8), same wheel order as B (71)",
            var_p.J,
            var_d.J,
            "the printed third row (+1/b, -1/b) orders the wheels (right, left) while B (71) orders "
            "them (left, right): in the printed plant motor 1 drives the left wheel but feels the "
            "right wheel's back-EMF and rotor inertia. With the order of (73) for both, the map "
            "from U to h'' has a negative determinant and the decentralised law (63) cannot "
            "stabilise it; with the order of (71) it has a positive one",
        )
    )
    rows += dissipation_rows()
    for var in (var_d, var_p):
        rows += physical_rows(var)
    rows += reduction_rows(var_d, var_p)
    from derive.traction import traction_rows  # it builds on plant, like these rows

    rows += traction_rows(var_d) + traction_rows(var_p)
    return rows


def physical_rows(var: P.Variant) -> list[Row]:
    rows = []
    tag = f"[{var.name} plant]"
    Mdot = P.ddt(var.M, P.q, P.qd)
    ok, m = is_zero(Mdot - 2 * var.C + (Mdot - 2 * var.C).T)
    rows.append(Row("(27)", f"{tag} M' - 2C skew-symmetric [{m}]", HOLDS if ok else "FAILS"))
    minors = [sp.simplify(var.M[:k, :k].det()) for k in (1, 2, 3)]
    pos = all(
        all(float(mi.evalf(subs=pt)) > 0 for mi in minors)
        for pt in _points(set().union(*[mi.free_symbols for mi in minors]) | {sym.theta}, 50, 1)
        for pt in [{**pt, sym.m_c: 32.0, sym.d: 0.265, sym.I_w: 8.0}]
    )
    rows.append(
        Row(
            "(27)",
            f"{tag} M symmetric positive definite (leading minors at Table 1 values, 50 seeded theta)",
            HOLDS if (var.M == var.M.T and pos) else "FAILS",
        )
    )
    red = P.reduce(var)
    ok, m = is_zero(red.constraint_term)
    rows.append(
        Row("(31)", f"{tag} the constraint force is eliminated: B-dagger A^T = 0 [{m}]", HOLDS if ok else "FAILS")
    )
    rows.append(power_balance_row(var, red))
    return rows


def power_balance(var: P.Variant, red: P.Reduced) -> sp.Expr:
    """U.I - (copper + friction + damping + dE/dt + disturbance power) along the plant, K_b = K_m.

    E = chassis kinetic energy (from the variant's own M) + rotor kinetic energy (rotor speed
    r_g^-1 J-dagger q') + magnetic energy 1/2 L |I|^2."""
    qdot = red.S * P.hdot
    omega_m = red.Jp * qdot / sym.r_g
    energy = (
        (qdot.T * red.M * qdot)[0] / 2 + sym.J_m * omega_m.dot(omega_m) / 2 + sym.L_m * P.current.dot(P.current) / 2
    )
    state = sp.Matrix([sym.theta, sym.v, sym.w, sym.i1, sym.i2])
    rates = sp.Matrix([sym.w, *red.hddot, *red.idot])
    dE = (sp.Matrix([energy]).jacobian(state) * rates)[0]
    losses = (
        sym.R_m * P.current.dot(P.current)
        + qdot.dot(P.F_sym)  # viscous and Coulomb friction, whatever F is
        + sym.B_m * omega_m.dot(omega_m)
        + qdot.dot(P.tau_d)
        + P.current.dot(P.tau_v)
    )
    return (P.voltage.dot(P.current) - losses - dE).subs(sym.K_b, sym.K_m)


def power_balance_row(var: P.Variant, red: P.Reduced) -> Row:
    res = power_balance(var, red).subs(P.friction_substitution())
    what = (
        f"[{var.name} plant] power balance: U.I = R|I|^2 + F(q').q' + B_m|w_m|^2 + d/dt(chassis + rotor "
        "kinetic + magnetic energy) + disturbance power, with K_b = K_m (SI units) and F the friction law "
        "(every term of plant.friction_terms) substituted"
    )
    ok, m = is_zero(res)
    if ok:
        return Row("(28)", f"{what} [{m}]", HOLDS)
    syms = sorted(res.free_symbols, key=str)
    f = sp.lambdify(syms, res, modules=["mpmath"])
    worst = max(abs(float(f(*[pt[x] for x in syms]))) for pt in _points(syms, 5, 2))
    return Row(
        "(28)",
        what,
        "FAILS",
        "",
        f"residual up to {worst:.3g} W at 5 seeded states",
        "the printed plant creates or destroys energy: its motor and wheel ordering (73) vs (71) "
        "do not describe one machine",
    )


def dissipation_rows() -> list[Row]:
    """Each friction term F_k(q') dissipates: F_k . q' >= 0 for every q' and heading, with the sign
    as printed and smoothed (tanh), at 200 seeded points with every coefficient >= 0."""
    rows = []
    for name, term in P.friction_terms(P.qd).items():
        power = term.dot(P.qd)
        worst = math.inf
        for width in (0.0, 0.05):
            expr = power.subs(sym.eps_f, width)
            syms = sorted(expr.free_symbols, key=str)
            f = sp.lambdify(syms, expr, modules=["math", {"sign": lambda x: math.copysign(1.0, x) if x else 0.0}])
            for pt in _points(syms, 100, 5):
                worst = min(worst, float(f(*[pt[x] for x in syms])))
        ok = worst >= -1e-12
        rows.append(
            Row(
                "(70)",
                f"{name} dissipates: F . q' >= 0 (sign and tanh, 200 seeded q', theta, coefficients >= 0)",
                HOLDS if ok else "FAILS",
                "",
                "" if ok else f"F . q' = {worst:.3g} W at a seeded point",
                "" if ok else "the term feeds energy into the robot: it is not friction",
            )
        )
    return rows


def reduction_rows(var_d: P.Variant, var_p: P.Variant) -> list[Row]:
    rows = []
    S = P.selection_matrix()
    hdd = sp.Matrix([sym.vd, sym.wd])
    qdot = S * P.hdot
    qddot = P.ddt(qdot, P.q, qdot) + S * hdd
    rows.append(
        compare(
            "(30)", "q'' = S h'' + S' h' from differentiating (8)", S * hdd + P.ddt(S, P.q, qdot) * P.hdot, qddot, ""
        )
    )
    red = P.reduce(var_d)
    ok, m = is_zero(red.JpS_dot)
    rows.append(
        Row(
            "(35)",
            f"d(J-dagger)/dt S + J-dagger S' = 0 (J-dagger S is constant), so those terms of (32), (35) vanish [{m}]",
            HOLDS if ok else "FAILS",
        )
    )
    H_d = P.lumped_H_derived(red)
    # consistency of the passage: along the solved plant, H = U - h'' identically
    sub = {sym.vd: red.hddot[0], sym.wd: red.hddot[1], sym.di1: red.idot[0], sym.di2: red.idot[1]}
    ok, m = is_zero(H_d.subs(sub) + red.hddot - P.voltage)
    rows.append(Row("(34)", f"(31)-(33) combine to h'' + H = U with H as derived [{m}]", HOLDS if ok else "FAILS"))
    rows.append(
        compare(
            "(35)",
            "lumped H as printed vs eliminating tau_R (31) and I (32) from (33)",
            P.lumped_H_printed(red),
            H_d,
            "the back-EMF term K_b r_g^-1 J-dagger S multiplies h' (velocity), not h''; the identity "
            "I is 2x2, not 3x3. The controller never uses H (it is estimated), so only the "
            "diagnostic 'true H' is affected; wmrsab evaluates H as U - h'' from the plant",
        )
    )
    return rows


# ---------------------------------------------------------------- controller


def controller_rows(law: Callable[[sab.Channel], sp.Expr] | None = None) -> list[Row]:
    c = sab.channel(1)
    law = law or sab.control_law
    rows: list[Row] = []
    H_sym, hdd = c.H, sp.Symbol("hddot_1", real=True)
    rows.append(
        compare(
            "(40)",
            "z3' = e'' with (34): e'' = h_d'' - h'' = h_d'' + H - U",
            c.hdd_d - sp.Symbol("hdot_1", real=True),
            c.hdd_d - hdd,
            "printed 'h_d'' - h'' ' has a velocity where the acceleration belongs; the next equality "
            "(h_d'' + H - U) and everything after it use the acceleration",
        )
    )
    U_sym = sp.Symbol("U_1", real=True)
    ok, m = is_zero((c.hdd_d - hdd).subs(hdd, U_sym - H_sym) - (c.hdd_d + H_sym - U_sym))
    rows.append(Row("(40)", f"second equality h_d'' - h'' = h_d'' + H - U given (34) [{m}]", HOLDS if ok else "FAILS"))
    total, theta = sab.taylor_sum(c)
    rows.append(
        compare("(42)", "the Taylor sum (41) equals Theta^T Y with Y of (43)", total, theta.dot(sab.regressor(c)), "")
    )
    ok = len(sab.regressor(c)) == sab.n_theta()
    rows.append(
        Row(
            "(43)",
            f"length of Y is m1 + m2 + m3 + 1 = {sab.n_theta()} for the emitted maximum orders {sab.MAX_ORDERS}",
            HOLDS if ok else "FAILS",
        )
    )
    H_model = c.theta.dot(sab.regressor(c)) + c.eps
    rows.append(
        compare(
            "(48)", "(40) with H of (44) substituted", c.hdd_d + H_model - U_sym, sab.error_dynamics(c, U_sym)[c.z3], ""
        )
    )
    zd_free = {c.z1: c.z2, c.z2: c.z3}
    rows.append(
        compare(
            "(51)",
            "V1' along z1' = z2",
            c.z2 * c.z1,
            sab.rate_along(sab.V1(c), c, {c.z1: c.z2}, sp.zeros(sab.n_theta(), 1)),
            "",
        )
    )
    rows.append(
        compare(
            "(53)",
            "(51) with the virtual control (52)",
            -c.k1 * c.z1**2,
            (c.z2 * c.z1).subs(c.z2, sab.virtual_z2(c)),
            "",
        )
    )
    V2dot = sab.rate_along(sab.V2(c), c, zd_free, sp.zeros(sab.n_theta(), 1))
    rows.append(
        compare("(57)", "V2' along (54)-(55)", c.z2 * c.z1 + (c.z2 + c.k1 * c.z1) * (c.z3 + c.k1 * c.z2), V2dot, "")
    )
    printed_59 = -c.k1 * c.z1**2 - c.k2 * (c.z2 + c.k1 * c.z1) ** 2
    rows.append(
        compare(
            "(58)",
            "V2' of (57) with the printed virtual control (58) against (59)",
            V2dot.subs(c.z3, sab.printed_virtual_z3(c)),
            printed_59,
            "with the printed '+ k1 z2' the cross terms do not cancel. The virtual control that gives "
            "(59) is z3 = -(k1+k2) z2 - (1+k1 k2) z1; the printed '+ k1 z2' is the k1 z2 of (57) "
            "carried into (58). Only (59) and (63) are used downstream, and both follow from the "
            "derived form",
        )
    )
    rows.append(
        compare("(59)", "V2' with the derived virtual control", V2dot.subs(c.z3, sab.virtual_z3(c)), printed_59, "")
    )
    # (61): full V3 derivative along (46)-(48) with an arbitrary Theta_hat'
    th_dot = sp.Matrix(sp.symbols(f"thetahatdot_0:{sab.n_theta()}", real=True))
    U = law(c)
    zd = sab.error_dynamics(c, U_sym)
    V3dot_U = sab.rate_along(sab.V3(c), c, zd, th_dot)
    S = sab.sliding_variable(c)
    printed_61_rest = (
        c.z1 * c.z2
        + (c.z2 + c.k1 * c.z1) * (c.z3 + c.k1 * c.z2)
        + S * (zd[c.z3] + c.k1 * c.z3 + c.z2 + c.k2 * (c.z3 + c.k1 * c.z2))
    )
    theta_err = c.theta - c.theta_hat
    rows.append(
        compare(
            "(61)",
            "V3' of (60) along (46)-(48)",
            printed_61_rest - theta_err.dot(sp.zeros(sab.n_theta(), 1)) / c.gamma,  # printed: Theta' = 0
            V3dot_U,
            "the last term is -(1/gamma)(Theta - Theta_hat)^T Theta_hat' (printed with Theta', which is "
            "zero for constant Theta and would make the adaptation law (65) meaningless)",
        )
    )
    printed_62 = (
        c.z1 * c.z3  # printed z1 z2'
        + (c.z2 + c.k1 * c.z1) * (c.z3 + c.k1 * c.z2)
        + S
        * (c.hdd_d + c.theta.dot(sab.regressor(c)) + c.rho - U_sym + c.k1 * c.z3 + c.z2 + c.k2 * (c.z3 + c.k1 * c.z2))
        - theta_err.dot(th_dot) / c.gamma
    )
    derived_62 = V3dot_U.subs(c.eps, 0) + c.rho * sp.Abs(S)  # V3' <= this when |eps| <= rho
    rows.append(
        compare(
            "(62)",
            "upper bound of V3' using |eps| <= rho (45)",
            printed_62,
            derived_62,
            "two misprints: the first sum is z1 z1' = z1 z2 (printed z1 z2'), and the bound of s eps "
            "is rho |s|, not s rho: with s < 0 the printed right-hand side is below V3'. (64) and "
            "(66) do not depend on (62) once the sign term of (63) is used",
        )
    )
    V3dot = V3dot_U.subs(U_sym, U)
    printed_64 = (
        c.z1 * c.z2
        + (c.z2 + c.k1 * c.z1) * (c.z3 + c.k1 * c.z2)
        + S * theta_err.dot(sab.regressor(c))
        - S
        * (
            c.k1 * c.z3 + c.z2 + c.k2 * (c.z3 + c.k1 * c.z2)
            - (1 + c.k1 * c.k2) * c.z2 - (c.k1 + c.k2) * c.z3 - (c.z2 + c.k1 * c.z1) - c.k3 * S
        )
        - theta_err.dot(th_dot) / c.gamma
    )  # fmt: skip
    # with the sign of (63) written s/|s|, V3' = (64) + s eps - rho |s|; printed (64) is compared
    # with V3' minus that remainder (which is <= 0 under (45))
    derived_64 = V3dot - (S * c.eps - c.rho * sp.sign(S) * S)
    rows.append(
        compare(
            "(64)",
            "V3' after the control law (63), less s eps - rho |s| (which is <= 0 when |eps| <= rho)",
            printed_64,
            derived_64,
            "the third sum enters with '+', not '-': s(-(z2 + k1 z1) - k3 s). As printed, the k3 "
            "term would be +k3 s^2 and (66) could not follow; with the sign corrected (64) leads to (66)",
        )
    )
    V3dot_adapt = V3dot.subs(dict(zip(th_dot, sab.adaptation_law(c))))
    derived_66 = -c.k1 * c.z1**2 - c.k2 * (c.z2 + c.k1 * c.z1) ** 2 - c.k3 * S**2
    ok, m = is_zero(V3dot_adapt - derived_66 - (S * c.eps - c.rho * sp.sign(S) * S))
    rows.append(
        Row(
            "(66)",
            "V3' with (63) and (65) equals (66) + s eps - rho |s|: the adaptation (65) cancels every "
            "Theta-error term, and V3' <= (66) exactly when |eps| <= rho (45); for |eps| > rho the "
            f"bound fails at s eps > rho |s| [{m}]",
            CONDITIONAL if ok else "FAILS",
            "",
            "" if ok else _fmt(sp.simplify(V3dot_adapt - derived_66)),
            "" if ok else "the stability proof does not go through for this law",
        )
    )
    return rows


def time_varying_reference_rows() -> list[Row]:
    """(21)-(26) and h_d'' with v_ref(t), w_ref(t) varying in time, and the path reference."""
    from derive import reference as R

    rows = []
    # h_d'' against the total time derivative of (22) with e_p, v_ref, w_ref functions of t
    E = [sp.Function(f"E{k}")(sym.t) for k in (1, 2, 3)]
    Vr, Wr = sp.Function("Vr")(sym.t), sp.Function("Wr")(sym.t)
    law_t = K.kinematic_law(sp.Matrix(E)).subs({sym.v_ref: Vr, sym.w_ref: Wr})
    total = law_t.diff(sym.t)
    rates = K.posture_error_rates(sym.v, sym.w)  # in e_p, v_ref, w_ref
    to_t = {**dict(zip(K.ep, E)), sym.v_ref: Vr, sym.w_ref: Wr}
    total = total.subs({E[k].diff(sym.t): rates[k].subs(to_t) for k in range(3)})
    total = total.subs({Vr.diff(sym.t): sym.vdot_ref, Wr.diff(sym.t): sym.wdot_ref})
    total = total.subs({Vr: sym.v_ref, Wr: sym.w_ref}).subs(dict(zip(E, K.ep)))
    ok, m = is_zero(total - K.desired_acceleration())
    rows.append(
        Row(
            "(22)",
            "h_d'' emitted = d/dt of (22) with e_p(t) along the real robot's (v, w) by (18)-(20) and v_ref(t), "
            f"w_ref(t) varying: the explicit terms dh_d'/dv_ref v_ref' + dh_d'/dw_ref w_ref' included [{m}]",
            HOLDS if ok else "FAILS",
        )
    )
    Vk = K.lyapunov_k()
    ok = all(sp.diff(Vk, r) == 0 for r in (sym.v_ref, sym.w_ref))
    rows.append(
        Row(
            "(26)",
            "with time-varying v_ref(t), w_ref(t): V_k (24) does not depend on them, so (21), (23), (25) and (26) "
            "hold at every t (they are pointwise identities); V_k' <= 0 then needs v_ref(t) >= 0 on [0, T], "
            "the condition the runtime checks for every reference before a run",
            CONDITIONAL if ok else "FAILS",
        )
    )
    # a path x(t), y(t) and the reference robot that follows it, on the closed-form figure-eight
    p = R.lemniscate()
    D = R.lemniscate_derivatives()
    r = R.path_speeds(D)
    th = sp.atan2(p[1].diff(sym.t), p[0].diff(sym.t))
    follows = sp.Matrix([r[0] * sp.cos(th) - p[0].diff(sym.t), r[0] * sp.sin(th) - p[1].diff(sym.t)])
    ok1, m1 = is_zero(follows, seed=8)
    ok2, m2 = is_zero(sp.Matrix([th.diff(sym.t) - r[1], r[0].diff(sym.t) - r[2], r[1].diff(sym.t) - r[3]]), seed=9)
    rows.append(
        Row(
            "(10)",
            "a path reference: the robot (10) with theta_ref = atan2(y', x'), v_ref = |p'| moves along p "
            f"(v cos theta = x', v sin theta = y'), on the figure-eight at seeded t [{m1}]",
            HOLDS if ok1 else "FAILS",
        )
    )
    rows.append(
        Row(
            "(12)",
            "w_ref = (x' y'' - y' x'')/|p'|^2 is d/dt atan2(y', x'), and the emitted v_ref', w_ref' (from "
            f"the third derivatives of x, y) are the time derivatives of v_ref, w_ref, on the figure-eight [{m2}]",
            HOLDS if ok2 else "FAILS",
        )
    )
    return rows


GROUPS = ("plant", "law", "loop", "comparison")


ROW_PARTS = ("kinematic", "time_varying_reference", "generator", "plant", "controller", "comparison")


def rows_of(parts: tuple[str, ...] = ROW_PARTS) -> dict[str, list[Row]]:
    """The rows of each named part of all_rows (tagged with its group): parts can be computed in
    separate processes and joined in ROW_PARTS' order."""
    from derive.comparison_checks import comparison_rows  # it builds on this module
    from derive.generator_checks import generator_rows

    makers = {
        "kinematic": (kinematic_rows, "law"),
        "time_varying_reference": (time_varying_reference_rows, "law"),
        "generator": (generator_rows, "law"),
        "plant": (plant_rows, "plant"),
        "controller": (controller_rows, "law"),
        "comparison": (comparison_rows, "comparison"),
    }
    return {part: [replace(r, group=makers[part][1]) for r in makers[part][0]()] for part in parts}


def all_rows() -> list[Row]:
    """Every check on the SymPy model; the checks on the emitted loop are in loop_checks."""
    rows = rows_of()
    return [r for part in ROW_PARTS for r in rows[part]]


def markdown(rows: list[Row]) -> str:
    head = (
        "# Verification of the paper's equations\n\n"
        "Written by `python -m derive` from `derive/checks.py` and `derive/loop_checks.py`; do not edit by hand.\n"
        "Wheel convention: 1 = left, 2 = right. 'MISPRINT': the printed form differs from the "
        "derivation; 'FAILS': a property does not hold. Where a printed form differs, only the "
        "differing entries [i,j] (counted from 0) are shown, with their simplified difference (printed - derived). "
        "`python -m derive` exits non-zero when an outcome differs from the one recorded in "
        "`derive/expected.py`.\n\n"
    )

    def cell(text: str) -> str:
        return text.replace("|", "\\|") if "$" not in text else text  # |x| in a cell must not end it

    body = ""
    for group in GROUPS:
        sel = [r for r in rows if r.group == group]
        if not sel:
            continue
        body += f"## {group}\n\n| eq | checked | outcome | printed | derived | printed - derived | consequence |\n"
        body += "|---|---|---|---|---|---|---|\n"
        body += "".join(
            "| "
            + " | ".join(
                cell(c) for c in (r.eq, r.checked, r.status, r.printed, r.derived, r.difference, r.consequence)
            )
            + " |\n"
            for r in sel
        )
        body += "\n"

    def count(group: str) -> str:
        sel = [r for r in rows if r.group == group]
        mis = sum(r.status == MISPRINT for r in sel)
        fail = sum(r.status == "FAILS" for r in sel)
        return f"{group}: {len(sel)} rows, {mis} misprints, {fail} failures"

    return head + body + f"{len(rows)} rows. " + "; ".join(count(g) for g in GROUPS) + ".\n"
