"""The comparison controllers on the torque-input plant: ASMDAC (81)-(88) and ASGRC (89)-(93).

Both controllers neglect the actuators and command wheel torques, so they run on the same robot
(same M, C, friction (70), chassis disturbance tau_d (74)) without motor electrics or rotors:
the torque plant below. The motor voltage disturbance tau_v (75) has no counterpart there.

Readings the paper leaves open (stated in docs/modelling.md and the report):
- ASMDAC: M0, C0, B0 are the reduced nominal model S^T M S, S^T (M S' + C S), S^T B in the
  task coordinates h = [h1, theta] of (30), with the controller's own copy of Table 1; its e_dot is
  e_c = eta2 - h' of (86), its h'' (needed by (85)) is the plant's acceleration.
- ASGRC has no kinematic law: it tracks the reference robot in the same task coordinates,
  h_r = [v_ref t, theta_ref(t)], e = h - h_r, e_dot = h' - [v_ref, w_ref]; its generalised force
  (89) is mapped to wheel torques by B0^-1.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import sympy as sp

from derive import kinematics as K
from derive import plant as P
from derive import reference as R
from derive import symbols as sym
from derive.closed_loop import disturbances
from derive.parameters import ordered, symbols

tau_w = sp.Matrix(sp.symbols("tau_L tau_R", real=True))  # wheel torques, wheel 1 = left
TORQUE_STATE = (sym.x, sym.y, sym.theta, sym.h1, sym.v, sym.w)
NOMINAL = dict(zip((sym.b, sym.d, sym.I_w, sym.m_c, sym.r_w), symbols("", "nominal")))
HDD = sp.Matrix([sym.vd, sym.wd])
# the scenario keys the torque plant leaves out by design (the runtime refuses any other key of
# [robot] or [disturbance] that is not an input of these loops)
NOT_MODELLED = ("motor.*", "disturbance.a2", "disturbance.b2", "simulation.saturation", "simulation.current_limit")


def torque_plant_hddot(red: P.Reduced) -> sp.Matrix:
    """h'' of the robot driven by wheel torques: (31) with tau_R = tau_w, solved for h''."""
    torque = red.tau_R.subs(P.LAMBDA, 0)
    D = torque.jacobian(HDD).applyfunc(sp.expand)
    rest = (tau_w - torque.subs({sym.vd: 0, sym.wd: 0})).applyfunc(sp.expand)
    return D.adjugate() * rest / D.det()


def nominal_model(var: P.Variant) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix]:
    """M0, C0, B0 of the reduced model M0 h'' + C0 h' = B0 tau (true parameters)."""
    S = P.selection_matrix()
    Sdot = P.ddt(S, P.q, S * P.hdot)
    C = var.C.subs(dict(zip(P.qd, S * P.hdot)))
    M0 = (S.T * var.M * S).applyfunc(sp.simplify)
    C0 = (S.T * (var.M * Sdot + C * S)).applyfunc(sp.simplify)
    B0 = (S.T * var.B).applyfunc(sp.simplify)
    return M0, C0, B0


def _norm(vec: sp.Matrix) -> sp.Expr:
    return sp.sqrt(sum(c**2 for c in vec))


def _unit_or_layer(vec: sp.Matrix, outer_gain: sp.Expr, outer_when: sp.Boolean, layer: sp.Matrix) -> sp.Matrix:
    """outer_gain * vec / |vec| where outer_when, else layer (the saturations (87) and (90))."""
    n = sp.Max(_norm(vec), sp.Float(1e-300))
    return sp.Matrix([sp.Piecewise((outer_gain * c / n, outer_when), (lc, True)) for c, lc in zip(vec, layer)])


@dataclass(frozen=True)
class ComparisonLoop:
    name: str
    state: tuple
    params: tuple
    rhs: sp.Matrix
    outputs: sp.Matrix
    output_names: tuple[str, ...]
    not_modelled: tuple[str, ...] = NOT_MODELLED


def _disturbed_plant(red: P.Reduced, torque: sp.Matrix) -> sp.Matrix:
    td, _ = disturbances()
    hdd = (
        torque_plant_hddot(red)
        .subs(P.friction_substitution())
        .subs({**dict(zip(P.tau_d, td)), **dict(zip(tau_w, torque))})
    )
    qdot = P.selection_matrix() * P.hdot
    return sp.Matrix([*qdot, sym.v, *hdd])


REF_STATE = (sym.x_r, sym.y_r, sym.th_r)
J_idx = sp.symbols("J_e1 J_e2 J_e3 J_e4", real=True)


def _reference_rates() -> sp.Matrix:
    return sp.Matrix([sym.v_ref * sp.cos(sym.th_r), sym.v_ref * sp.sin(sym.th_r), sym.w_ref])


# --- ASMDAC (Liu et al. 2020), (81)-(88), gains of Table 4
xi1 = sp.Symbol("xi1", real=True)
D_hat = sp.Matrix(sp.symbols("D_hat1 D_hat2", real=True))
k_hat = sp.Symbol("k_hat", real=True)
ec0 = sp.Matrix(sp.symbols("ec0_1 ec0_2", real=True))  # e_c(0), constant, set by the runtime
Qg, Pg, Ng, beta_a, zeta_a, l1, l2, gam1, gam2, k_d, k_e, k_f = (
    symbols("asmdac", k)[0]
    for k in ["Q", "P", "N", "beta", "zeta", "l1", "l2", "gamma1", "gamma2", "k_d", "k_e", "k_f"]
)
printed_ff = symbols("asmdac", "printed_81")[0]  # 1: the feedforward of (81) as printed


def eta2(e: sp.Matrix = K.ep) -> sp.Matrix:
    """(82)."""
    return sp.Matrix(
        [sym.v_ref * sp.cos(e[2]) + k_d * xi1, sym.w_ref + k_e * sym.v_ref * e[1] + k_f * sym.v_ref * sp.sin(e[2])]
    )


def xi1_rate(e1: sp.Expr) -> sp.Expr:
    """(83)-(84)."""
    return -Qg * xi1 + (Pg - xi1) * sp.Max(0, e1) - (Ng + xi1) * sp.Max(0, -e1)


def eta2_rate() -> sp.Matrix:
    """eta2' along the real motion (v, w) and (83), in the error symbols e_p."""
    law = eta2()
    ref = sp.Matrix([sym.v_ref, sym.w_ref])
    ref_rates = law.jacobian(ref) * sp.Matrix([sym.vdot_ref, sym.wdot_ref])  # v_ref(t), w_ref(t) vary in time
    return (
        law.jacobian(K.ep) * K.posture_error_rates(sym.v, sym.w) + law.diff(xi1) * xi1_rate(K.ep[0]) + ref_rates
    ).applyfunc(sp.expand)


def sliding_variable() -> sp.Matrix:
    """s of (86), with e_c = eta2 - h'."""
    return eta2() - P.hdot - ec0 * sp.exp(-beta_a * sym.t)


def sat87(sv: sp.Matrix) -> sp.Matrix:
    return _unit_or_layer(sv, k_hat, k_hat * _norm(sv) >= zeta_a, k_hat**2 * sv / zeta_a)


def asmdac_feedforward(printed: bool) -> sp.Matrix:
    """The acceleration feedforward of (81): printed e_c(0) e^{-beta t} + eta2; derived from s' = -sat(s)."""
    if printed:
        return ec0 * sp.exp(-beta_a * sym.t) + eta2()
    return beta_a * ec0 * sp.exp(-beta_a * sym.t) + eta2_rate()


def asmdac_torque(var: P.Variant, feedforward: sp.Matrix, sat_term: sp.Matrix | None = None) -> sp.Matrix:
    """(81) with the nominal model of the controller's own parameters."""
    M0, C0, B0 = (m.subs(NOMINAL) for m in nominal_model(var))
    sat_term = sat87(sliding_variable()) if sat_term is None else sat_term
    return B0.inv() * M0 * (M0.inv() * C0 * P.hdot + feedforward + D_hat + sat_term)


def asmdac_loop(red: P.Reduced, var: P.Variant) -> ComparisonLoop:
    ep_expr = K.posture_error()
    sub = dict(zip(K.ep, ep_expr))
    ff = (1 - printed_ff) * asmdac_feedforward(False) + printed_ff * asmdac_feedforward(True)
    tau = asmdac_torque(var, ff).subs(sub)
    plant = _disturbed_plant(red, tau)
    hdd_plant = plant[4:6, 0]
    M0, C0, B0 = (m.subs(NOMINAL) for m in nominal_model(var))
    L = sp.diag(l1, l2)
    D_rate = L * D_hat - L * (-hdd_plant - M0.inv() * C0 * P.hdot + M0.inv() * B0 * tau)  # (85)
    sv = sliding_variable().subs(sub)
    e_c = (eta2() - P.hdot).subs(sub)
    rates = [
        ep_expr[0] ** 2 + ep_expr[1] ** 2,
        ep_expr[2] ** 2,
        sp.Integer(0),  # (79): not defined for ASMDAC (no e of its own)
        e_c[0] ** 2 + e_c[1] ** 2,
    ]
    rhs = sp.Matrix(
        [*plant, *_reference_rates(), xi1_rate(ep_expr[0]), *D_rate, gam1 * (_norm(sv) - gam2 * k_hat), 0, 0, *rates]
    )
    outputs = sp.Matrix([*ep_expr, *e_c, *tau, *sv, *eta2().subs(sub)])
    names = ("e_p1", "e_p2", "e_p3", "edot1", "edot2", "tau1", "tau2", "s1", "s2", "eta2_1", "eta2_2")
    state = (*TORQUE_STATE, *REF_STATE, xi1, *D_hat, k_hat, *ec0, *J_idx)
    params = ordered(rhs.free_symbols | outputs.free_symbols | R.free_symbols())
    return ComparisonLoop("asmdac", state, params, rhs, outputs, names)


def asmdac_kinematic_loop() -> ComparisonLoop:
    """ASMDAC's kinematic law (82)-(84) with perfect velocity tracking: the robot moves with
    (v, w) = eta2 exactly, whatever its dynamics. Its e1, e2 of (77)-(78) are what (82)-(84) give
    on their own, a floor that no dynamic controller under them can go below by tracking eta2."""
    ep_expr = K.posture_error()
    sub = dict(zip(K.ep, ep_expr))
    v_c, w_c = eta2().subs(sub)
    rates = [ep_expr[0] ** 2 + ep_expr[1] ** 2, ep_expr[2] ** 2, sp.Integer(0), sp.Integer(0)]
    rhs = sp.Matrix(
        [v_c * sp.cos(sym.theta), v_c * sp.sin(sym.theta), w_c, *_reference_rates(), xi1_rate(ep_expr[0]), *rates]
    )
    outputs = sp.Matrix([*ep_expr, v_c, w_c])
    names = ("e_p1", "e_p2", "e_p3", "eta2_1", "eta2_2")
    state = (sym.x, sym.y, sym.theta, *REF_STATE, xi1, *J_idx)
    params = ordered(rhs.free_symbols | outputs.free_symbols | R.free_symbols())
    # no plant at all: the robot, its disturbances and its motors are left out by design
    return ComparisonLoop(
        "asmdac_kinematic", state, params, rhs, outputs, names, ("robot.*", "disturbance.*", *NOT_MODELLED)
    )


# --- ASGRC (Roy et al. 2017), (89)-(93), gains of Table 6
h1_r = sp.Symbol("h1_ref", real=True)
theta_hat = sp.Matrix(sp.symbols("theta_hat0:3", real=True))
gamma_a = sp.Symbol("gamma_hat", real=True)  # the adaptive gamma of (91)
alpha = (*symbols("asgrc", "alpha"), *symbols("asgrc", "alpha3"))
zeta_g, w_g, beta_g = (symbols("asgrc", k)[0] for k in ("zeta", "w", "beta"))
G, Om = symbols("asgrc", "G"), symbols("asgrc", "Omega")


def asgrc_errors() -> tuple[sp.Matrix, sp.Matrix]:
    e = sp.Matrix([sym.h1 - h1_r, sym.theta - sym.th_r])
    edot = sp.Matrix([sym.v - sym.v_ref, sym.w - sym.w_ref])
    return e, edot


def asgrc_law() -> tuple[sp.Matrix, sp.Matrix, sp.Expr]:
    """(89)-(92): the generalised force tau, [theta_hat', gamma'] and rho_hat."""
    e, edot = asgrc_errors()
    ef = edot + sp.diag(*Om) * e
    zeta = sp.Matrix([*e, *edot])
    nz, nef = _norm(zeta), _norm(ef)
    rho_hat = theta_hat[0] + theta_hat[1] * nz + theta_hat[2] * nz**2 + gamma_a  # (91)
    dtau = _unit_or_layer(ef, rho_hat, nef >= w_g, rho_hat * ef / w_g)  # (90)
    tau = -e - sp.diag(*G) * ef - dtau  # (89)
    grow = sp.Or(e.dot(edot) > 0, theta_hat[0] <= 0, theta_hat[1] <= 0, theta_hat[2] <= 0, gamma_a <= beta_g)
    active = nef >= w_g
    th_rate = [
        sp.Piecewise((0, sp.Not(active)), (alpha[j] * nz**j * nef, grow), (-alpha[j] * nz**j * nef, True))
        for j in range(3)
    ]
    g_rate = sp.Piecewise((0, sp.Not(active)), (alpha[3] * nef, grow), (-zeta_g * alpha[3] * nz**4, True))
    return tau, sp.Matrix([*th_rate, g_rate]), rho_hat


def asgrc_loop(red: P.Reduced, var: P.Variant) -> ComparisonLoop:
    tau_h, adapt, _ = asgrc_law()
    _, _, B0 = nominal_model(var)
    tau = B0.subs(NOMINAL).inv() * tau_h
    plant = _disturbed_plant(red, tau)
    e, edot = asgrc_errors()
    ep_expr = K.posture_error()
    rates = [ep_expr[0] ** 2 + ep_expr[1] ** 2, ep_expr[2] ** 2, e[0] ** 2 + e[1] ** 2, edot[0] ** 2 + edot[1] ** 2]
    rhs = sp.Matrix([*plant, *_reference_rates(), sym.v_ref, *adapt, *rates])
    outputs = sp.Matrix([*ep_expr, *e, *edot, *tau, *tau_h])
    names = ("e_p1", "e_p2", "e_p3", "e1", "e2", "edot1", "edot2", "tau1", "tau2", "tau_h1", "tau_h2")
    state = (*TORQUE_STATE, *REF_STATE, h1_r, *theta_hat, gamma_a, *J_idx)
    params = ordered(rhs.free_symbols | outputs.free_symbols | R.free_symbols())
    return ComparisonLoop("asgrc", state, params, rhs, outputs, names)


@cache
def loops() -> list[ComparisonLoop]:
    var = P.derived_variant()
    red = P.reduce(var)
    return [asmdac_loop(red, var), asgrc_loop(red, var), asmdac_kinematic_loop()]
