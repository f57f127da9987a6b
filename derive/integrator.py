"""The fixed-step integrator of the closed loop: ETDRK4 (Cox & Matthews, J. Comput. Phys. 2002).

Why: the armature pole -R/L (about -1600 1/s) is three orders of magnitude faster than anything
the controller does, and the horizon is 100 s. An explicit Runge-Kutta method would need h < 2 ms
for stability alone. ETDRK4 integrates the linear part x' = lambda x exactly (lambda diagonal:
-R_m/L_m on the two currents, 0 elsewhere, where the method reduces to classical RK4), so the
step is chosen by accuracy, not by the electrical pole.
"""

from __future__ import annotations

import casadi as ca

SERIES_BELOW = 1.0  # |z| below which the phi functions use their Taylor series (no cancellation)
SERIES_TERMS = 18


def phi(k: int, z: ca.SX) -> ca.SX:
    """phi_k(z) = sum_j z^j / (j + k)!, with the closed form away from 0."""
    series = ca.SX(0)
    fact = 1.0
    for j in range(k):
        fact *= j + 1  # k!
    term_den = fact
    zpow = ca.SX(1)
    for j in range(SERIES_TERMS):
        series += zpow / term_den
        zpow = zpow * z
        term_den *= j + k + 1
    zc = ca.if_else(ca.fabs(z) < SERIES_BELOW, 1.0, z)  # keeps the unused branch finite
    closed = ca.exp(zc)
    fj = 1.0
    zj = ca.SX(1)
    for j in range(k):
        closed -= zj / fj
        zj = zj * zc
        fj *= j + 1
    closed = closed / zj if k > 0 else closed
    return ca.if_else(ca.fabs(z) < SERIES_BELOW, series, closed)


def etdrk4_step(f: ca.Function, lam: ca.Function, nx: int, np_: int) -> ca.Function:
    """One step x(t) -> x(t + h) of x' = f(t, x, p), split as lambda(p) * x + N(t, x, p)."""
    t, h = ca.SX.sym("t"), ca.SX.sym("h")
    x, p = ca.SX.sym("x", nx), ca.SX.sym("p", np_)
    L = lam(p)

    def N(tt, xx):
        return f(tt, xx, p) - L * xx

    z, zh = h * L, h * L / 2
    e1, e2 = ca.exp(z), ca.exp(zh)
    p1h = h / 2 * ca.vertcat(*[phi(1, zh[i]) for i in range(nx)])  # (e^{z/2} - 1)/lambda
    ph = [ca.vertcat(*[phi(k, z[i]) for i in range(nx)]) for k in (1, 2, 3)]
    f1 = h * (ph[0] - 3 * ph[1] + 4 * ph[2])
    f2 = h * (2 * ph[1] - 4 * ph[2])
    f3 = h * (4 * ph[2] - ph[1])
    Nu = N(t, x)
    a = e2 * x + p1h * Nu
    Na = N(t + h / 2, a)
    b = e2 * x + p1h * Na
    Nb = N(t + h / 2, b)
    c = e2 * a + p1h * (2 * Nb - Nu)
    Nc = N(t + h, c)
    x_next = e1 * x + f1 * Nu + f2 * (Na + Nb) + f3 * Nc
    return ca.Function("step", [t, x, h, p], [x_next], ["t", "x", "h", "p"], ["x_next"])
