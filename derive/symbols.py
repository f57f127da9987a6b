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

from derive.parameters import symbol, symbols

t = sp.Symbol("t", real=True)

# --- plant state: posture q = [x, y, theta] of O_p, travelled arc h1, task velocity h' = [v, w],
# --- armature currents of the left/right motors.
x, y, theta = sp.symbols("x y theta", real=True)
h1, v, w = sp.symbols("h1 v w", real=True)
i1, i2 = sp.symbols("i1 i2", real=True)
PLANT_STATE = (x, y, theta, h1, v, w, i1, i2)
PLANT_STATE_NAMES = ("x", "y", "theta", "h1", "v", "w", "i1", "i2")
# the fast, strongly damped states (L/R): the adaptive step holds them to simulation.current_tol
CURRENT_NAMES = ("i1", "i2")

# accelerations used when an identity is stated in terms of them
vd, wd = sp.symbols("vdot wdot", real=True)
di1, di2 = sp.symbols("i1dot i2dot", real=True)

# --- inputs of the plant
U1, U2 = sp.symbols("U1 U2", real=True)
td1, td2, td3 = sp.symbols("tau_d1 tau_d2 tau_d3", real=True)
tv1, tv2 = sp.symbols("tau_v1 tau_v2", real=True)

# --- parameters: declared once, with their defaults, units and bounds, in derive/parameters.py
b, d, I_w, m_c, r_w = (symbol(n) for n in ("b", "d", "I_w", "m_c", "r_w"))
R_m, L_m, K_b, K_m, J_m, B_m, r_g = (symbol(n) for n in ("R_m", "L_m", "K_b", "K_m", "J_m", "B_m", "r_g"))
f_v, f_c = symbol("f_v"), symbol("f_c")
eps_f = symbol("eps_f")  # width of the smoothed Coulomb sign; 0 = sign

# --- reference (10)-(12): v_ref(t), w_ref(t) and their time derivatives are time-varying inputs
# of the derivation (the loop substitutes reference.reference_values() for them)
v_ref, w_ref = sp.symbols("v_ref w_ref", real=True)
vdot_ref, wdot_ref = sp.symbols("vdot_ref wdot_ref", real=True)
REF_VALUES = (v_ref, w_ref, vdot_ref, wdot_ref)
v_const, w_const = symbol("v_const"), symbol("w_const")  # the constant speeds of the circle and the line
x_r, y_r, th_r = sp.symbols("x_ref y_ref theta_ref", real=True)

# --- kinematic gains (22)
k_a, k_b, k_c = symbol("ka"), symbol("kb"), symbol("kc")

# the two decentralised copies (i = 1, 2) of the per-channel gains
k1, k2, k3 = symbols("gains", "k1"), symbols("gains", "k2"), symbols("gains", "k3")
gam, rho = symbols("gains", "gamma"), symbols("gains", "rho")
eps_s = symbol("eps_s")  # width of the smoothed sign in (63); 0 = sign
e0, de0 = symbols("gains", "e0"), symbols("gains", "edot0")  # Taylor expansion points of (41)

# disturbances (74)-(75): offsets a, amplitudes b, angular frequency of the sine
a1, b1 = symbols("disturbance", "a1"), symbols("disturbance", "b1")
a2, b2 = symbols("disturbance", "a2"), symbols("disturbance", "b2")
w_dist = symbol("w_dist")

U_max = symbol("U_max")
sat_on = symbol("sat_on")  # 1: clip U at +-U_max, 0: apply U as computed
I_max = symbol("I_max")
cl_on = symbol("cl_on")  # 1: the drive keeps |i| <= I_max, 0: no current limit
