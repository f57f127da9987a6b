"""Symbols of the model: states, inputs and the ordered parameter vector.

Every physical constant, gain and reference speed is a symbol here, so that it becomes an
*input* of the emitted functions: changing a value never needs new code.

Wheel convention (stated once, used everywhere): wheel/motor 1 is the LEFT wheel, wheel/motor 2
is the RIGHT wheel. This is the ordering in which the printed input matrix B (71) is correct, and
the only one in which the decentralised law (63), U_i -> motor i, has a positive control gain
(see VERIFICATION.md, row (73)).
"""

from __future__ import annotations

import sympy as sp

t = sp.Symbol("t", real=True)

# --- plant state: posture q = [x, y, theta] of O_p, travelled arc h1, task velocity h' = [v, w],
# --- armature currents of the left/right motors.
x, y, theta = sp.symbols("x y theta", real=True)
h1, v, w = sp.symbols("h1 v w", real=True)
i1, i2 = sp.symbols("i1 i2", real=True)
PLANT_STATE = (x, y, theta, h1, v, w, i1, i2)
PLANT_STATE_NAMES = ("x", "y", "theta", "h1", "v", "w", "i1", "i2")

# accelerations used when an identity is stated in terms of them
vd, wd = sp.symbols("vdot wdot", real=True)
di1, di2 = sp.symbols("i1dot i2dot", real=True)

# --- inputs of the plant
U1, U2 = sp.symbols("U1 U2", real=True)
td1, td2, td3 = sp.symbols("tau_d1 tau_d2 tau_d3", real=True)
tv1, tv2 = sp.symbols("tau_v1 tau_v2", real=True)

# --- plant parameters (Tables 1, 2 and the friction of (70))
b, d, I_w, m_c, r_w = sp.symbols("b d I_w m_c r_w", positive=True)
R_m, L_m, K_b, K_m, J_m, B_m, r_g = sp.symbols("R_m L_m K_b K_m J_m B_m r_g", positive=True)
f_v, f_c = sp.symbols("f_v f_c", nonnegative=True)
eps_f = sp.Symbol("eps_f", nonnegative=True)  # width of the smoothed Coulomb sign; 0 = sign

PLANT_PARAMS = (b, d, I_w, m_c, r_w, R_m, L_m, K_b, K_m, J_m, B_m, r_g, f_v, f_c, eps_f)

# --- reference (10)-(12)
v_ref, w_ref = sp.symbols("v_ref w_ref", real=True)
x_r, y_r, th_r = sp.symbols("x_ref y_ref theta_ref", real=True)

# --- kinematic gains (22)
k_a, k_b, k_c = sp.symbols("ka kb kc", positive=True)


def pair(name: str, **assumptions: bool) -> tuple[sp.Symbol, sp.Symbol]:
    """The two decentralised copies (i = 1, 2) of a per-channel symbol."""
    return sp.symbols(f"{name}_1 {name}_2", **assumptions)


k1, k2, k3 = pair("k1", positive=True), pair("k2", positive=True), pair("k3", positive=True)
gam, rho = pair("gamma", positive=True), pair("rho", positive=True)
eps_s = sp.Symbol("eps_s", nonnegative=True)  # width of the smoothed sign in (63); 0 = sign
e0, de0 = pair("e0", real=True), pair("edot0", real=True)  # Taylor expansion points of (41)

# disturbances (74)-(75): offsets a, amplitudes b, angular frequency of the sine
a1, b1 = sp.symbols("a1_1:4", real=True), sp.symbols("b1_1:4", real=True)
a2, b2 = pair("a2", real=True), pair("b2", real=True)
w_dist = sp.Symbol("w_dist", nonnegative=True)

U_max = sp.Symbol("U_max", positive=True)
sat_on = sp.Symbol("sat_on", nonnegative=True)  # 1: clip U at +-U_max, 0: apply U as computed
