"""Gate rows of the linearised loop (linearised.py), on the emitted functions: the equilibrium is
one, the error loop is the loop, the Jacobian is the loop's, the sampled parts reassemble it, and
the one-period map tends to I + T_c A. Each is shown able to fail (tests/test_linearised_rows.py)."""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.linalg import expm

from derive import closed_loop as CL
from derive import linearised as LIN
from derive.loop_checks import N_POINTS, _sample_params, _sample_state
from derive.loop_checks import _row as loop_row
from derive.verification import HOLDS, Row

FD_RTOL = 1e-5  # a central difference of step 1e-6 (relative) agrees to about 1e-8 on these rates
STILL = ("a1_", "b1_", "a2_", "b2_", "e0_", "edot0_", "path_on")  # the disturbances off, e0 = 0, no path
PERIODS = 1e-5 / 2.0 ** np.arange(4)  # s: the one-period map's approach to I + T A
ORDER = (1.8, 2.2)  # the observed order of |Phi - I - T A| that the row accepts (2 expected)


def _params(rng: np.random.Generator, k: int) -> np.ndarray:
    """The loop checks' seeded parameters, still (no disturbance, e0 = 0), a line on odd points."""
    p = _sample_params(rng, path=False)
    for i, name in enumerate(CL.PARAM_NAMES):
        if name.startswith(STILL):
            p[i] = 0.0
    if k % 2:
        p[CL.PARAM_NAMES.index("w_const")] = 0.0
    return p


def _row(eq: str, what: str, gap: float, consequence: str) -> Row:
    return loop_row(eq, what, gap, consequence, shapes="circle and line")


def _gap(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / (1 + np.abs(a) + np.abs(b))))


def _points(rng: np.random.Generator, n_xi: int):
    """(k, parameters, xi, the reference's heading) at seeded points."""
    for k in range(N_POINTS):
        yield k, _params(rng, k), rng.uniform(-0.5, 0.5, n_xi), rng.uniform(-np.pi, np.pi)


def _d(f: ca.Function) -> np.ndarray:
    return np.zeros(f.size1_in(3))


def equilibrium_row(by_name: dict[str, ca.Function]) -> Row:
    """The rates of error_loop vanish at error_equilibrium, anywhere on the Taylor continuum."""
    loop, eq = by_name["error_loop"], by_name["error_equilibrium"]
    rng = np.random.default_rng(20)
    worst = 0.0
    for _, p, _, head in _points(rng, len(LIN.STATE)):
        xi = np.asarray(eq(p, rng.uniform(-1, 1, len(LIN.FREE)), head), float).ravel()
        rates = np.asarray(loop(0.0, xi, p, _d(loop), head)[0], float).ravel()
        worst = max(worst, float(np.max(np.abs(rates)) / (1 + np.max(np.abs(xi)))))
    return _row(
        "(22), (63)",
        "[linearised] the settled loop: error_loop's rates vanish at error_equilibrium (the steady motion, "
        "Theta_hat_i0 = U_i, every higher Taylor coefficient anywhere on its continuum) at any heading",
        worst,
        "the analysis linearises at a point the loop does not rest at (its bound and modes are of another loop)",
    )


def _error_map(X: ca.SX) -> ca.SX:
    """phi of linearised.py on the emitted loop's state (numerically the same map)."""
    at = {n: X[i] for i, n in enumerate(CL.STATE_NAMES)}
    th = at["theta"]
    dx, dy = at["x_ref"] - at["x"], at["y_ref"] - at["y"]
    e_p = [ca.cos(th) * dx + ca.sin(th) * dy, -ca.sin(th) * dx + ca.cos(th) * dy, at["theta_ref"] - th]
    e = [at["h_d1"] - at["h1"], at["h_d2"] - th]
    rest = [at[n] for n in LIN.STATE_NAMES[5:]]
    return ca.vertcat(*e_p, *e, *rest)


def invariance_row(by_name: dict[str, ca.Function]) -> Row:
    """error_loop at phi(X) is D phi(X) f(X) of the emitted closed loop, at seeded states, times
    and reference poses: the loop lives in error coordinates (it is invariant), as derived."""
    loop, f = by_name["error_loop"], by_name["closed_loop_derived"]
    X, t, P = ca.SX.sym("x", len(CL.STATE)), ca.SX.sym("t"), ca.SX.sym("p", len(CL.PARAMS))
    D = ca.SX.zeros(f.size1_in(3))
    phi = _error_map(X)
    heading = X[CL.STATE_NAMES.index("theta_ref")]
    both = ca.Function("invariance", [t, X, P], [loop(t, phi, P, D, heading)[0], ca.jtimes(phi, X, f(t, X, P, D))])
    rng = np.random.default_rng(21)
    worst = 0.0
    for k in range(N_POINTS):
        a, b = both(rng.uniform(0, 10), _sample_state(rng), _params(rng, k))
        worst = max(worst, _gap(a, b))
    return _row(
        "(17)-(20)",
        "[linearised] error_loop at the error coordinates phi(X) and the reference's heading equals D phi(X) f(X) of "
        "closed_loop_derived at seeded states, times and reference poses (it is invariant but for the heading)",
        worst,
        "the error loop is not the loop that runs (a state mapped wrongly, or a dependence on the pose left in)",
    )


def jacobian_row(by_name: dict[str, ca.Function]) -> Row:
    """error_loop's Jacobian output against a central finite-difference Jacobian of its rates."""
    loop = by_name["error_loop"]
    rng = np.random.default_rng(22)
    worst = 0.0
    for _, p, xi, head in _points(rng, len(LIN.STATE)):
        xi[LIN.STATE_NAMES.index("v")] += 0.3  # moving: the wheels' Coulomb signs away from 0
        A = np.asarray(loop(0.0, xi, p, _d(loop), head)[1], float)
        fd = np.zeros_like(A)
        for j in range(len(xi)):
            h = 1e-6 * (1 + abs(xi[j]))
            up, down = xi.copy(), xi.copy()
            up[j] += h
            down[j] -= h
            diff = np.asarray(loop(0.0, up, p, _d(loop), head)[0]) - np.asarray(loop(0.0, down, p, _d(loop), head)[0])
            fd[:, j] = diff.ravel() / (2 * h)
        worst = max(worst, float(np.max(np.abs(A - fd)) / (1 + np.max(np.abs(A)))))
    ok = worst <= FD_RTOL
    return Row(
        "(Jacobian)",
        "[linearised] error_loop's emitted Jacobian A equals a central finite-difference Jacobian of its rates "
        f"[{N_POINTS} seeded points, circle and line, largest gap {worst:.1e} of max |A|, accepted {FD_RTOL:g}]",
        HOLDS if ok else "FAILS",
        "",
        "",
        "" if ok else "the analysis's eigenvalues and period bound are of another matrix than the loop's slope",
    )


def _sampled_at(by_name, p, xi, head):
    samp = by_name["sampled_error_loop"]
    d = _d(samp)
    U = np.asarray(samp(0.0, xi, p, d, np.zeros(2), head)[2], float).ravel()
    return [np.asarray(v, float) for v in samp(0.0, xi, p, d, U, head)]


def reassembly_row(by_name: dict[str, ca.Function]) -> Row:
    """The sampled loop's parts at U held = U(xi): F_h + c = the loop's rates, A_h + B_h G + C = A."""
    loop = by_name["error_loop"]
    rng = np.random.default_rng(23)
    worst = 0.0
    for _, p, xi, head in _points(rng, len(LIN.STATE)):
        rates, A = (np.asarray(v, float) for v in loop(0.0, xi, p, _d(loop), head))
        F_h, c, _, A_h, B_h, G, C = _sampled_at(by_name, p, xi, head)
        worst = max(worst, _gap(F_h + c, rates), _gap(A_h + B_h @ G + C, A))
    return _row(
        "(29), (65)",
        "[linearised] the sampled loop's parts reassemble the loop: with U held at the law's U, F_h + c = the error "
        "loop's rates and A_h + B_h G + C = A, at seeded points",
        worst,
        "the one-period map is of another loop than the continuous one (a term held that moves, or moved twice)",
    )


def period_map(A_h: np.ndarray, B_h: np.ndarray, G: np.ndarray, C: np.ndarray, T: float) -> np.ndarray:
    """Phi = e^{A_h T} + Gamma_h G + T C, the zero-order hold by the augmented exponential."""
    n, m = B_h.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A_h, B_h
    E = expm(aug * T)
    return E[:n, :n] + E[:n, n:] @ G + T * C


def one_period_row(by_name: dict[str, ca.Function], compose=period_map) -> Row:
    """|Phi(T) - I - T A| at the equilibrium falls at order 2 as T halves (Phi -> I + T A)."""
    loop, eq = by_name["error_loop"], by_name["error_equilibrium"]
    rng = np.random.default_rng(24)
    worst_order, worst_rel = [], 0.0
    for _, p, _, head in _points(rng, len(LIN.STATE)):
        xi = np.asarray(eq(p, np.zeros(len(LIN.FREE)), head), float).ravel()
        A = np.asarray(loop(0.0, xi, p, _d(loop), head)[1], float)
        _, _, _, A_h, B_h, G, C = _sampled_at(by_name, p, xi, head)
        gaps = [np.linalg.norm(compose(A_h, B_h, G, C, T) - np.eye(len(xi)) - T * A) for T in PERIODS]
        worst_order.append(float(np.min(np.log2(np.array(gaps[:-1]) / np.array(gaps[1:])))))
        worst_rel = max(worst_rel, gaps[-1] / np.linalg.norm(PERIODS[-1] * A))
    order = min(worst_order)
    ok = ORDER[0] <= order <= ORDER[1] and worst_rel < 1e-2
    return Row(
        "(sampled)",
        "[linearised] the one-period map of the sampled loop (U held over T_c, forward-Euler controller), "
        "Phi = e^(A_h T) + Gamma_h G + T C, tends to I + T A: |Phi - I - T A| falls at order 2 as T halves from "
        f"10 us [{N_POINTS} seeded equilibria, smallest observed order {order:.3f}, relative gap {worst_rel:.1e}]",
        HOLDS if ok else "FAILS",
        "",
        "",
        "" if ok else "the sampled loop's linearisation is not consistent with the continuous loop's",
    )


def linearised_rows(funcs: list[ca.Function]) -> list[Row]:
    by_name = {f.name(): f for f in funcs}
    rows = [
        equilibrium_row(by_name),
        invariance_row(by_name),
        jacobian_row(by_name),
        reassembly_row(by_name),
        one_period_row(by_name),
    ]
    return [Row(**{**r.__dict__, "group": "loop"}) for r in rows]
