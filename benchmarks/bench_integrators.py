"""`python benchmarks/bench_integrators.py` (`nox -s bench-integrators`): why the adaptive ETDRK4 step stops at 25 ms (issue 14).

On the smoothed problem's steady state (t = 40..100 s, started from the converged run's state at
40 s), fixed steps of 25, 50 and 100 ms of three exponential Runge-Kutta methods and three linear
parts, each against the converged run (compiled ETDRK4, fixed 0.25 ms):

- Cox & Matthews ETDRK4 (what derive/integrator.py emits; stiff order 2 in Hochbruck & Ostermann's
  analysis), Krogstad's ETDRK4-B (stiff order 3) and Hochbruck & Ostermann's five-stage method
  (stiff order 4, SIAM J. Numer. Anal. 43, 2005);
- the linear part: the 4 x 4 electromechanical block at rest (the default), that block's Jacobian
  at every step, and the Jacobian of all 35 non-index states, refreshed every simulated second.

First, the compiled adaptive default at several tolerances, index_tol and current_tol (seconds). The study
itself runs in NumPy on the CasADi VM's right-hand side, with scipy.linalg.expm for the phi functions:
slow, and only for this comparison. It prints the relative error of the indices e3 and e4 (the
sensitive ones: e3 = integral of (theta_ref - theta)^2) and the heading error at t = 100 s.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
from bench import SMOOTH, loop_graph  # benchmarks/bench.py, beside this file

from wmrsab._runtime.generated import load_model, model_json
from wmrsab.reference import build
from wmrsab.result import INDEX_STATES
from wmrsab.scenario import Scenario, with_changes
from wmrsab.simulate import integrate, parameter_vector

T_START, T_END = 40.0, 100.0


def _phis(A: np.ndarray, h: float) -> tuple[np.ndarray, ...]:
    """exp(hA), phi1(hA), phi2(hA), phi3(hA) from one exponential of the augmented matrix."""
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((4 * n, 4 * n))
    M[:n, :n] = A * h
    for k in range(3):
        M[k * n : (k + 1) * n, (k + 1) * n : (k + 2) * n] = np.eye(n)
    E = expm(M)[:n]
    return E[:, :n], E[:, n : 2 * n], E[:, 2 * n : 3 * n], E[:, 3 * n :]


def _cox_matthews(N, t, u, h, C):
    E, p1, p2, p3, Eh, q1, _, _ = C
    Nu = N(t, u)
    a = Eh @ u + h / 2 * q1 @ Nu
    Na = N(t + h / 2, a)
    b = Eh @ u + h / 2 * q1 @ Na
    Nb = N(t + h / 2, b)
    c = Eh @ a + h / 2 * q1 @ (2 * Nb - Nu)
    Nc = N(t + h, c)
    return E @ u + h * ((p1 - 3 * p2 + 4 * p3) @ Nu + (2 * p2 - 4 * p3) @ (Na + Nb) + (4 * p3 - p2) @ Nc)


def _krogstad(N, t, u, h, C):
    E, p1, p2, p3, Eh, q1, q2, _ = C
    Nu = N(t, u)
    a = Eh @ u + h / 2 * q1 @ Nu
    Na = N(t + h / 2, a)
    b = a + h * q2 @ (Na - Nu)
    Nb = N(t + h / 2, b)
    c = E @ u + h * p1 @ Nu + 2 * h * p2 @ (Nb - Nu)
    Nc = N(t + h, c)
    return E @ u + h * ((p1 - 3 * p2 + 4 * p3) @ Nu + (2 * p2 - 4 * p3) @ (Na + Nb) + (4 * p3 - p2) @ Nc)


def _hochbruck_ostermann(N, t, u, h, C):
    E, p1, p2, p3, Eh, q1, q2, q3 = C
    N1 = N(t, u)
    N2 = N(t + h / 2, Eh @ u + h * (0.5 * q1) @ N1)
    N3 = N(t + h / 2, Eh @ u + h * ((0.5 * q1 - q2) @ N1 + q2 @ N2))
    N4 = N(t + h, E @ u + h * ((p1 - 2 * p2) @ N1 + p2 @ (N2 + N3)))
    a52 = 0.5 * q2 - p3 + 0.25 * p2 - 0.5 * q3
    a54 = 0.25 * q2 - a52
    a51 = 0.5 * q1 - 2 * a52 - a54
    N5 = N(t + h / 2, Eh @ u + h * (a51 @ N1 + a52 @ (N2 + N3) + a54 @ N4))
    return E @ u + h * ((p1 - 3 * p2 + 4 * p3) @ N1 + (-p2 + 4 * p3) @ N4 + (4 * p2 - 8 * p3) @ N5)


METHODS: dict[str, Callable] = {
    "Cox-Matthews (default)": _cox_matthews,
    "Krogstad": _krogstad,
    "Hochbruck-Ostermann": _hochbruck_ostermann,
}


def study(steps: tuple[float, ...] = (0.025, 0.05, 0.1)) -> list[str]:
    import casadi as ca

    model = load_model()
    names = model.state
    nx = len(names)
    sc = with_changes(Scenario(), {"simulation": SMOOTH})
    fine = with_changes(sc, {"simulation": {"integrator": "fixed", "h": 2.5e-4, "h_start": 2.5e-4}})
    ref_states, ts, *_ = integrate(fine, "auto", build(fine))
    k0, k1 = int(np.argmin(abs(ts - T_START))), int(np.argmin(abs(ts - T_END)))
    f, t, x, _, d0 = loop_graph(sc)
    fx = f(t, x, parameter_vector(sc), d0)
    fun = ca.Function("fun", [t, x], [fx, ca.jacobian(fx, x)])
    block = list(model_json()["stiff_block"])  # the default linear part's states
    non_index = [i for i, n in enumerate(names) if n not in INDEX_STATES]

    def embed(J: np.ndarray, idx: list[int]) -> np.ndarray:
        L = np.zeros((nx, nx))
        L[np.ix_(idx, idx)] = J[np.ix_(idx, idx)]
        return L

    rest = embed(np.asarray(fun(0.0, np.zeros(nx))[1]), block)

    def linear_part(part: str, k: int, every: int, tk: float, u: np.ndarray, L: np.ndarray | None):
        """The linear part for step k (the same object when it is kept)."""
        if part == "4x4 block at rest (default)":
            return rest
        if part == "4x4 block, every step":
            return embed(np.asarray(fun(tk, u)[1]), block)
        return embed(np.asarray(fun(tk, u)[1]), non_index) if k % every == 0 or L is None else L

    watched = [names.index(n) for n in ("J_e3", "J_e4", "theta")]
    header = f"{'method':<24}{'linear part':<30}" + "".join(f"{f'h = {h * 1e3:g} ms':>30}" for h in steps)
    lines = [
        f"smoothed problem, steady state t = {T_START:g}..{T_END:g} s from the converged state; against fixed 0.25 ms",
        "each cell: relative error of e3, e4 at t = 100 s / absolute heading error (rad)",
        header,
    ]
    combos = [(m, "4x4 block at rest (default)") for m in METHODS] + [
        ("Cox-Matthews (default)", "4x4 block, every step"),
        ("Cox-Matthews (default)", "35 states, every 1 s"),
    ]
    for method, part in combos:
        cells = []
        for h in steps:
            every = round(1.0 / h)
            u, tk, L, C = ref_states[k0].copy(), T_START, None, None
            for k in range(round((T_END - T_START) / h)):
                new = linear_part(part, k, every, tk, u, L)
                if new is not L:
                    L = new
                    C = (*_phis(L, h), *_phis(L, h / 2))

                def N(s, y, L=L):
                    return np.asarray(fun(s, y)[0]).ravel() - L @ y

                u = METHODS[method](N, tk, u, h, C)
                tk = T_START + (k + 1) * h
            e3, e4, th = (u[i] - ref_states[k1, i] for i in watched)
            r3 = abs(e3) / abs(ref_states[k1, watched[0]])
            r4 = abs(e4) / abs(ref_states[k1, watched[1]])
            cells.append(f"{r3:.1e}, {r4:.1e} / {abs(th):.0e}")
        lines.append(f"{method:<24}{part:<30}" + "".join(f"{c:>30}" for c in cells))
    return lines


def tolerances() -> list[str]:
    """The adaptive default on the smoothed problem at several tolerances, index_tol and current_tol: steps and
    index errors against CVODES at rtol 1e-11 (at T, and the largest over [0, T])."""
    from bench import _integration_only, cvodes_peer, index_errors, run_cvodes

    sc = with_changes(Scenario(), {"simulation": SMOOTH})
    ref, _ = run_cvodes(cvodes_peer(sc, 1e-11), sc)
    names = load_model().state
    lines = [
        "adaptive ETDRK4 on the smoothed problem, T = 100 s; index error against CVODES rtol 1e-11",
        f"{'rtol':>8}{'atol':>8}{'index_tol':>11}{'current_tol':>13}{'steps':>8}{'index error at T':>18}{'over [0, T]':>13}",
    ]
    rows = (
        (1e-3, 1.0, 10.0),
        (1e-3, 1e-3, 1.0),
        (1e-3, 1e-3, 10.0),
        (1e-4, 1e-3, 10.0),
        (1e-5, 1e-3, 10.0),
        (1e-6, 1e-3, 10.0),
        (1e-6, 1e-3, 1.0),
    )
    for rtol, index_tol, current_tol in rows:
        change = {"rtol": rtol, "atol": rtol / 10, "index_tol": index_tol, "current_tol": current_tol}
        states, steps = _integration_only(with_changes(sc, {"simulation": change}))()
        at_t, running = index_errors(states, ref, names)
        lines.append(
            f"{rtol:>8g}{rtol / 10:>8g}{index_tol:>11g}{current_tol:>13g}{steps:>8d}{at_t:>18.1e}{running:>13.1e}"
        )
    return lines


def step_sizes() -> list[str]:
    """Where the default run's steps go: their sizes, from the VM mirror of the driver (which takes
    the very same steps), on the smoothed problem."""
    from wmrsab._runtime.engine import StepStats, engine
    from wmrsab.simulate import adaptive_settings, initial_state

    sc = with_changes(Scenario(), {"simulation": SMOOTH})
    sim, vm, ref = sc.simulation, engine("vm"), build(sc)
    p = parameter_vector(sc)
    trace: list[tuple[float, float]] = []
    a, stats = adaptive_settings(vm, sim.variant, sim), StepStats(trace=trace)
    c = vm.step_ladder(sim.variant, p, ref, a)
    vm.run_adaptive(
        sim.variant, initial_state(sc), p, c, 0.0, round(sim.T / sim.sample), round(sim.sample / sim.h_max), ref, a,
        stats,
    )  # fmt: skip
    t, h = np.array(trace).T
    capped = np.isclose(h, sim.h_max)
    below = np.flatnonzero(~capped)
    after = t[below[-1]] + h[below[-1]] if len(below) else 0.0
    return [
        f"the default on the smoothed problem: {capped.sum()} of its {len(h)} steps at h_max = {sim.h_max:g} s, "
        f"every step from t = {after:.3g} s on; steps per size (ms): "
        + ", ".join(f"{k * 1e3:.3g}: {n}" for k, n in zip(*np.unique(h, return_counts=True), strict=True))
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python benchmarks/bench_integrators.py", description=__doc__.splitlines()[0])
    ap.add_argument("--no-study", dest="study", action="store_false", help="only the tolerance table (seconds)")
    args = ap.parse_args(argv)
    for line in [*step_sizes(), *tolerances()]:
        print(line, flush=True)
    if args.study:
        for line in study():
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
