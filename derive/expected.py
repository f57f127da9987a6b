"""The expected outcome of every check that does not simply hold.

`python -m derive` compares each row of VERIFICATION.md with this table and exits non-zero,
naming the rows, when an outcome differs: a check expected to hold that fails (a new failure
in the model, the law or the loop), or a known misprint that no longer shows (the printed form
or the derivation changed). Rows not listed here must hold. Edit this table only with a
reason: it records what the paper gets wrong, not what the code happens to do.
"""

MISPRINT, FAILS = "MISPRINT", "FAILS"

EXPECTED: dict[str, str] = {
    "(26) V_k' along the closed loop (23)": MISPRINT,
    "(67) inertia matrix M(q) against the Hessian of the chassis kinetic energy (I_w about C)": MISPRINT,
    "(68) Coriolis matrix C(q, q') against the Christoffel symbols of M": MISPRINT,
    "(73) wheel Jacobian J(q) from (1)-(4), (8), same wheel order as B (71)": MISPRINT,
    "(28) [printed plant] power balance: U.I = R|I|^2 + F(q').q' + B_m|w_m|^2 + d/dt(chassis + rotor kinetic + magnetic energy) + disturbance power, with K_b = K_m (SI units) and F the friction law (every term of plant.friction_terms) substituted": "FAILS",
    "(27) [printed plant] contact forces, Newton-Euler force: m a_C = the wheels' F_x = tau_R/r_w (31), the lateral -lambda (27), the normal forces, gravity and -(F + tau_d)": FAILS,
    "(27) [printed plant] contact forces, Newton-Euler moment: their moments about C = I_w w' e_z (no pitch or roll)": FAILS,
    "(35) lumped H as printed vs eliminating tau_R (31) and I (32) from (33)": MISPRINT,
    "(40) z3' = e'' with (34): e'' = h_d'' - h'' = h_d'' + H - U": MISPRINT,
    "(58) V2' of (57) with the printed virtual control (58) against (59)": MISPRINT,
    "(61) V3' of (60) along (46)-(48)": MISPRINT,
    "(62) upper bound of V3' using |eps| <= rho (45)": MISPRINT,
    "(64) V3' after the control law (63), less s eps - rho |s| (which is <= 0 when |eps| <= rho)": MISPRINT,
    "(81) printed feedforward e_c(0) e^(-beta t) + eta2 gives s' = -sat(s) - D_hat": MISPRINT,
}
