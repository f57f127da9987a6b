"""The whole loop: reference robot, kinematic law (22), SAB law (63)/(65), plant, indices (77)-(80).

Everything here is a SymPy expression in the closed-loop state X, the time t and the parameter
vector P; emit.py turns it into CasADi functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from derive import kinematics as K
from derive import plant as P
from derive import sab, traction
from derive import symbols as sym
from derive.parameters import declared, entry_of


def _vec(prefix: str, n: int) -> list[sp.Symbol]:
    return list(sp.symbols(f"{prefix}0:{n}", real=True))


NT = sab.n_theta()
CH = (sab.channel(1), sab.channel(2))

# closed-loop state layout
h_d = sp.symbols("h_d1 h_d2", real=True)
J_idx = sp.symbols("J_e1 J_e2 J_e3 J_e4", real=True)  # running integrals of (77)-(80), times T
STATE = (
    list(sym.PLANT_STATE)
    + [sym.x_r, sym.y_r, sym.th_r]
    + list(h_d)
    + [CH[0].z1, CH[1].z1]
    + list(CH[0].theta_hat)
    + list(CH[1].theta_hat)
    + list(J_idx)
)
STATE_NAMES = tuple(str(v) for v in STATE)

# the parameter vector of the SAB loops: every declared input except the comparison controllers'
COMPARISON_ONLY = ("asmdac", "asgrc")
PARAMS = tuple(
    p for p in declared() if entry_of(p).section not in COMPARISON_ONLY and entry_of(p).rule != "nominal_copy"
)
PARAM_NAMES = tuple(str(p) for p in PARAMS)

OUTPUT_NAMES = (
    "e_p1", "e_p2", "e_p3",
    "e1", "e2", "edot1", "edot2",
    "U1", "U2", "U1_raw", "U2_raw",
    "i1", "i2",
    "V_k", "V3_track",
    "thetahat_norm1", "thetahat_norm2",
    "H1", "H2", "H_hat1", "H_hat2",
    "hd_dot1", "hd_dot2", "hd_ddot1", "hd_ddot2",
    "tau_R1", "tau_R2",
    "v_ref", "w_ref",
    *traction.NAMES,
)  # fmt: skip

# what the driver watches at every accepted step (its peaks |m| and the time each spends above 0):
# the peaks of a run are these, never the output samples'; *_over > 0 is a limit exceeded
TRACTION_MONITOR = ("mu_required", "mu_over", "castor_lift", "wheel_lift")
MONITOR_NAMES = ("U1_raw", "U2_raw", "U1", "U2", "U_raw_over", "i1", "i2", *TRACTION_MONITOR)
HELD_MONITOR_NAMES = ("U1", "U2", "i1", "i2", *TRACTION_MONITOR)


def traction_monitor(ct: traction.Contact) -> list[sp.Expr]:
    """TRACTION_MONITOR: mu_required, its excess over the ground's mu, and the lift of the castor
    and of the less loaded wheel (their normal force < 0)."""
    return [ct.mu_required, ct.mu_required - traction.mu, -ct.N_castor, -sp.Min(ct.N[0], ct.N[1], evaluate=False)]


# the sign of (63) per channel as an input: held over one integration step by the adaptive integrator
SIGMA = sp.symbols("sigma_1 sigma_2", real=True)


@dataclass(frozen=True)
class Loop:
    rhs: sp.Matrix
    outputs: sp.Matrix
    reduced: P.Reduced  # the plant's reduced dynamics the loop was built from
    rhs_held: sp.Matrix  # rhs with sign(s_i) of (63) replaced by SIGMA[i]: rhs = rhs_held at SIGMA = sign(s)
    switching: sp.Matrix  # s_1, s_2 of (63)
    monitor: sp.Matrix  # MONITOR_NAMES
    variant: P.Variant  # the plant matrices the loop was built from


def disturbances() -> tuple[sp.Matrix, sp.Matrix]:
    """tau_d (74) and tau_v (75)."""
    sn = sp.sin(sym.w_dist * sym.t)
    td = sp.Matrix([a + bb * sn for a, bb in zip(sym.a1, sym.b1)])
    tv = sp.Matrix([a + bb * sn for a, bb in zip(sym.a2, sym.b2)])
    return td, tv


def saturate(u: sp.Expr) -> sp.Expr:
    # unevaluated: sympy's Max/Min compare their arguments pairwise, seconds on these expressions
    clipped = sp.Max(-sym.U_max, sp.Min(sym.U_max, u, evaluate=False), evaluate=False)
    return sym.sat_on * clipped + (1 - sym.sat_on) * u


def opposing_voltages(plant_u: sp.Matrix, inputs: dict) -> list[sp.Expr]:
    """E_i = U_i - L i_i' - R i_i of the plant's motor rows (33): the back-EMF and the voltage
    disturbance (75), all that the applied voltage works against beside R i."""
    rows = {sym.U1: plant_u[6], sym.U2: plant_u[7]}
    E = [sp.expand(u - sym.L_m * row - sym.R_m * cur) for (u, row), cur in zip(rows.items(), (sym.i1, sym.i2))]
    if any(e.has(sym.U1, sym.U2) for e in E):
        raise ValueError("the motor rows of the plant are not linear in U with unit gain over L")
    return [e.xreplace(inputs) for e in E]


def drive(u: sp.Expr, E: sp.Expr) -> sp.Expr:
    """The voltage the drive applies for a demand u: with simulation.current_limit, u clipped to
    E +- R I_max (then L i' = U - R i - E points inward at |i| = I_max, so |i| <= I_max holds from
    rest); then the supply's clip at U_max (saturate), which lowers |i| further."""
    limited = sp.Max(E - sym.R_m * sym.I_max, sp.Min(E + sym.R_m * sym.I_max, u, evaluate=False), evaluate=False)
    return saturate(sym.cl_on * limited + (1 - sym.cl_on) * u)


@dataclass(frozen=True)
class Driven:
    """A plant before its voltages are set: its rates with friction (70) in and U free, the friction
    substitution, the disturbances (74)-(75) as inputs, tau_d, and E of each motor row (the drive)."""

    rates: sp.Matrix
    fric: dict
    disturbed: dict
    tau_d: sp.Matrix
    E: list[sp.Expr]

    def with_demand(self, demand: list[sp.Expr]) -> dict:
        """The plant's inputs when the law demands these voltages: the drive's U and (74)-(75)."""
        return {sym.U1: drive(demand[0], self.E[0]), sym.U2: drive(demand[1], self.E[1]), **self.disturbed}


def driven(red: P.Reduced) -> Driven:
    td, tv = disturbances()
    disturbed = {**dict(zip(P.tau_d, td)), **dict(zip(P.tau_v, tv))}
    fric = P.friction_substitution()
    rates = P.plant_rhs(red).xreplace(fric)
    return Driven(rates, fric, disturbed, td, opposing_voltages(rates, disturbed))


def wheel_torques(red: P.Reduced, hddot: sp.Matrix, fric: dict, inputs: dict) -> sp.Matrix:
    """tau_R of (31) along a plant whose accelerations are hddot, with its friction and inputs."""
    # friction and inputs into the small tau_R first, the large accelerations (which hold neither)
    # last: the same expression, without walking the accelerations twice
    at = red.tau_R.subs(P.LAMBDA, 0).subs(fric).subs(inputs)
    return at.xreplace({sym.vd: hddot[0], sym.wd: hddot[1]})


def build(variant: P.Variant) -> Loop:
    red = P.reduce(variant)
    ep_expr = K.posture_error()
    ep_sub = dict(zip(K.ep, ep_expr))
    hd_dot = K.kinematic_law().xreplace(ep_sub)
    hd_ddot = K.desired_acceleration().xreplace(ep_sub)
    e = sp.Matrix([h_d[0] - sym.h1, h_d[1] - sym.theta])
    edot = hd_dot - P.hdot
    U_raw, U_held, S, th_dot, Vt, H_hat = [], [], [], [], [], []
    for i, c in enumerate(CH):
        sub = {c.z2: e[i], c.z3: edot[i], c.hdd_d: hd_ddot[i]}
        U_raw.append(sab.control_law(c, sign_fn=lambda z: P.smooth_sign(z, sym.eps_s)).xreplace(sub))
        U_held.append(sab.control_law(c, sign_fn=lambda z, i=i: P.smooth_sign(z, sym.eps_s, SIGMA[i])).xreplace(sub))
        S.append(sab.sliding_variable(c).xreplace(sub))
        th_dot.extend(sab.adaptation_law(c).xreplace(sub))
        Vt.append(sab.V3_tracking(c).xreplace(sub))
        H_hat.append(c.theta_hat.dot(sab.regressor(c)).xreplace(sub))
    dp = driven(red)
    td, fric = dp.tau_d, dp.fric
    inputs = dp.with_demand(U_raw)
    U = sp.Matrix([inputs[sym.U1], inputs[sym.U2]])
    plant = dp.rates.xreplace(inputs)
    plant_held = dp.rates.xreplace(dp.with_demand(U_held))
    qr_dot = sp.Matrix([sym.v_ref * sp.cos(sym.th_r), sym.v_ref * sp.sin(sym.th_r), sym.w_ref])  # (10)
    idx_rates = [
        ep_expr[0] ** 2 + ep_expr[1] ** 2,
        ep_expr[2] ** 2,
        e[0] ** 2 + e[1] ** 2,
        edot[0] ** 2 + edot[1] ** 2,
    ]
    rhs = sp.Matrix([*plant, *qr_dot, *hd_dot, *e, *th_dot, *idx_rates])
    rhs_held = sp.Matrix([*plant_held, *qr_dot, *hd_dot, *e, *th_dot, *idx_rates])
    hddot_plant = plant[4:6, 0]
    tau_R = wheel_torques(red, hddot_plant, fric, inputs)
    Vk = K.lyapunov_k().xreplace(ep_sub)
    ct = traction.along_loop(variant, hddot_plant, tau_R, td)
    outputs = sp.Matrix(
        [
            *ep_expr, *e, *edot, *U, *U_raw, sym.i1, sym.i2,
            Vk, Vt[0] + Vt[1],
            sp.sqrt(CH[0].theta_hat.dot(CH[0].theta_hat)), sp.sqrt(CH[1].theta_hat.dot(CH[1].theta_hat)),
            U[0] - hddot_plant[0], U[1] - hddot_plant[1],  # the true H of (34), U - h''
            *H_hat, *hd_dot, *hd_ddot, *tau_R, sym.v_ref, sym.w_ref, *ct.as_column(),
        ]
    )  # fmt: skip
    over = sp.Max(sp.Abs(U_raw[0]), sp.Abs(U_raw[1]), evaluate=False) - sym.U_max
    monitor = sp.Matrix([*U_raw, *U, over, sym.i1, sym.i2, *traction_monitor(ct)])
    return Loop(rhs, outputs, red, rhs_held, sp.Matrix(S), monitor, variant)
