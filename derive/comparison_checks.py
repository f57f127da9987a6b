"""Rows of VERIFICATION.md for the comparison controllers (81)-(93) and their torque plant."""

from __future__ import annotations

import sympy as sp

from derive import comparison as CMP
from derive import plant as P
from derive import symbols as sym
from derive.verification import HOLDS, MISPRINT, Row, _fmt, is_zero

TRUE = {v: k for k, v in CMP.NOMINAL.items()}  # nominal parameters -> the plant's own


def torque_plant_row(var: P.Variant, red: P.Reduced) -> Row:
    """The torque plant is the nominal model plus the lumped disturbance that (85) estimates."""
    M0, C0, B0 = CMP.nominal_model(var)
    S = P.selection_matrix()
    model = M0.inv() * (B0 * CMP.tau_w - C0 * P.hdot - S.T * (P.F_sym + P.tau_d))
    ok, m = is_zero(CMP.torque_plant_hddot(red) - model, seed=7)
    what = "(31) with tau_R = tau_w gives h'' = M0^-1 (B0 tau - C0 h') - D, D = M0^-1 S^T (F + tau_d): the D that (85) estimates"
    return Row("(81)", f"{what} [{m}]", HOLDS if ok else "FAILS")


def feedforward_rows(var: P.Variant) -> list[Row]:
    """s' of (86) on the nominal plant (D = 0) under (81): -sat(s) - D_hat needs the derived feedforward."""
    M0, C0, B0 = CMP.nominal_model(var)
    sig = sp.Matrix(sp.symbols("sat_1 sat_2", real=True))
    ec0_term = CMP.beta_a * CMP.ec0 * sp.exp(-CMP.beta_a * sym.t)
    rows = []
    for printed in (False, True):
        ff = CMP.asmdac_feedforward(printed)
        tau = CMP.asmdac_torque(var, ff, sig).subs(TRUE)
        hdd = M0.inv() * (B0 * tau - C0 * P.hdot)
        sdot = CMP.eta2_rate() - hdd + ec0_term
        residual = sdot + sig + CMP.D_hat
        ok, m = is_zero(residual, seed=11)
        if not printed:
            rows.append(
                Row(
                    "(81)",
                    f"derived feedforward beta e_c(0) e^(-beta t) + eta2': s' = -sat(s) - D_hat on the nominal plant [{m}]",
                    HOLDS if ok else "FAILS",
                )
            )
        else:
            rows.append(
                Row(
                    "(81)",
                    f"printed feedforward e_c(0) e^(-beta t) + eta2 gives s' = -sat(s) - D_hat [{m}]",
                    HOLDS if ok else MISPRINT,
                    _fmt(CMP.asmdac_feedforward(True)) if not ok else "",
                    "`beta*e_c(0)*exp(-beta*t) + d/dt eta2` (d/dt along the real v, w and (83))" if not ok else "",
                    "as printed a velocity (eta2) is added to accelerations, and s' keeps the residual d/dt eta2 - eta2 + (beta - 1) e_c(0) e^(-beta t) "
                    "that only the switching term can fight; the code uses the derived feedforward (printed_81 = 1 runs the printed one, "
                    "and the report shows that run)"
                    if not ok
                    else "",
                )
            )
    return rows


def saturation_rows() -> list[Row]:
    """(87) and (90) switch between two branches; both are continuous at the switch."""
    rows = []
    sv = sp.Matrix(sp.symbols("s_1 s_2", real=True))
    n = sp.sqrt(sv[0] ** 2 + sv[1] ** 2)
    at_switch = {CMP.k_hat: CMP.zeta_a / n}  # k_hat |s| = zeta
    gap = (CMP.k_hat * sv / n - CMP.k_hat**2 * sv / CMP.zeta_a).subs(at_switch)
    ok, m = is_zero(gap, seed=3)
    rows.append(Row("(87)", f"sat(s) is continuous where k_hat |s| = zeta [{m}]", HOLDS if ok else MISPRINT))
    ef = sp.Matrix(sp.symbols("ef_1 ef_2", real=True))
    rho = sp.Symbol("rho_hat", positive=True)
    nef = sp.sqrt(ef[0] ** 2 + ef[1] ** 2)
    gap = (rho * ef / nef - rho * ef / CMP.w_g).subs(CMP.w_g, nef)
    ok, m = is_zero(gap, seed=4)
    rows.append(Row("(90)", f"Delta tau is continuous where |e_f| = w [{m}]", HOLDS if ok else MISPRINT))
    return rows


def comparison_rows() -> list[Row]:
    var = P.derived_variant()
    red = P.reduce(var)
    return [torque_plant_row(var, red), *feedforward_rows(var), *saturation_rows()]
