"""`nox -s bench`: one paper run (T = 100 s) as compiled code, CasADi VM and a SciPy baseline;
then sweep throughput (full runs per second) serial, on every core, and on a local Dask cluster.

The SciPy baseline integrates the same model (generated/numpy_model.py, plain Python) with
solve_ivp RK45 (rtol 1e-6: its step is held near 2 ms by the electrical pole anyway, so a tighter
tolerance costs more without a better baseline; LSODA did not finish a paper run in 12 minutes in our trial, stalled by the sign() switching). The table
shows how closely its indices agree with the compiled run's.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import time
from typing import Any

from wmrsab._runtime.engine import engine
from wmrsab._runtime.generated import load_model
from wmrsab.scenario import Scenario
from wmrsab.simulate import initial_state, parameter_vector, simulate


def _timed(fn, repeat: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def scipy_baseline(sc: Scenario, rtol: float) -> dict[str, float]:
    from scipy.integrate import solve_ivp

    model = load_model()
    spec = importlib.util.spec_from_file_location("numpy_model", model.root / "numpy_model.py")
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    p, x0 = parameter_vector(sc).tolist(), initial_state(sc)
    rhs = getattr(mod, f"closed_loop_{sc.simulation.variant}")
    T = sc.simulation.T
    d = [0.0] * len(model.reference_data)  # the paper's circle: no path data
    sol = solve_ivp(lambda t, x: rhs(t, x.tolist(), p, d), (0.0, T), x0, method="RK45", rtol=rtol, atol=rtol * 1e-2)
    return {f"e{k + 1}": float(sol.y[model.state.index(f"J_e{k + 1}"), -1] / T) for k in range(4)}


SMOOTH = {"switching": "smooth", "friction_sign": "smooth"}


def cvodes_peer(sc: Scenario, rtol: float):
    """CasADi's SUNDIALS CVODES on the generated closed loop (its expression graph, JIT-compiled with
    its exact Jacobian), from 0 to T in one call. Returns the integrator (built before any timing)."""
    import casadi as ca

    model = load_model()
    f = ca.Function.load(str(model.root / "casadi" / f"closed_loop_{sc.simulation.variant}.casadi"))
    t, x, p = ca.SX.sym("t"), ca.SX.sym("x", len(model.state)), ca.SX.sym("p", len(model.params))
    dae = {"t": t, "x": x, "p": p, "ode": f(t, x, p, ca.DM.zeros(len(model.reference_data)))}
    opts: dict[str, Any] = {
        "jit": True,
        "compiler": "shell",
        "jit_options": {"flags": ["-O1"], "verbose": False},
        "reltol": rtol,
        "abstol": rtol * 1e-2,
        "max_num_steps": 10**7,
    }
    return ca.integrator("cvodes", "cvodes", dae, 0.0, [sc.simulation.T], opts)


def _indices(model, xf, T: float) -> dict[str, float]:
    return {f"e{k}": float(xf[model.state.index(f"J_e{k}")] / T) for k in (1, 2, 3, 4)}


def run_cvodes(F, sc: Scenario) -> tuple[dict[str, float], int]:
    model = load_model()
    out = F(x0=initial_state(sc), p=parameter_vector(sc))
    import numpy as np

    return _indices(model, np.asarray(out["xf"]).ravel(), sc.simulation.T), int(F.stats()["nsteps"])


def cvodes_on_sign_law(sc: Scenario, rtol: float, budget: float) -> tuple[float, int, float]:
    """CVODES on the paper's discontinuous sign law, one second of simulated time per call, stopped
    after `budget` seconds of wall time: (simulated time reached, steps, wall time)."""
    import casadi as ca
    import numpy as np

    model = load_model()
    f = ca.Function.load(str(model.root / "casadi" / f"closed_loop_{sc.simulation.variant}.casadi"))
    t, x, p = ca.SX.sym("t"), ca.SX.sym("x", len(model.state)), ca.SX.sym("p", len(model.params))
    t0 = ca.SX.sym("t0")
    # time shifted per call so that one integrator serves every interval [t0, t0 + 1]
    dae = {"t": t, "x": x, "p": ca.vertcat(p, t0), "ode": f(t + t0, x, p, ca.DM.zeros(len(model.reference_data)))}
    opts: dict[str, Any] = {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"], "verbose": False},
            "reltol": rtol, "abstol": rtol * 1e-2, "max_num_steps": 200_000}  # fmt: skip
    F = ca.integrator("cvodes_sign", "cvodes", dae, 0.0, [1.0], opts)
    xk, pk = np.asarray(initial_state(sc)), parameter_vector(sc)
    reached, steps, start = 0.0, 0, time.perf_counter()
    while reached < sc.simulation.T and time.perf_counter() - start < budget:
        try:
            xk = np.asarray(F(x0=xk, p=np.r_[pk, reached])["xf"]).ravel()
        except RuntimeError:  # CVODES gave up inside the interval
            break
        steps += int(F.stats()["nsteps"])
        reached += 1.0
    return reached, steps, time.perf_counter() - start


def peer_table(repeat: int, budget: float) -> list[str]:
    """The compiled loop against CVODES: smoothed switching (both converge) and the sign law."""
    from wmrsab.scenario import with_changes

    smooth = with_changes(Scenario(), {"simulation": SMOOTH})
    ref_idx, _ = run_cvodes(cvodes_peer(smooth, 1e-11), smooth)  # a tight, independent reference
    t_c, r_c = _timed(lambda: simulate(smooth), repeat)
    steps_c = round(smooth.simulation.t_start / smooth.simulation.h_start) + round(
        (smooth.simulation.T - smooth.simulation.t_start) / smooth.simulation.h
    )
    rows = [("compiled ETDRK4 (fixed step)", t_c, steps_c, r_c.indices)]  # type: ignore[attr-defined]
    for rtol in (1e-6, 1e-8):
        F = cvodes_peer(smooth, rtol)
        t_v, (idx, steps) = _timed(lambda F=F: run_cvodes(F, smooth), repeat)
        rows.append((f"CVODES rtol {rtol:g} (JIT, exact Jacobian)", t_v, steps, idx))
    lines = [
        "smoothed switching and friction (tanh, eps 0.01), T = 100 s; reference: CVODES rtol 1e-11",
        f"{'back end':<44}{'time (s)':>10}{'steps':>9}{'ratio to compiled':>19}{'worst index rel. error':>24}",
    ]
    for name, t, steps, idx in rows:
        err = max(abs(idx[k] - ref_idx[k]) / abs(ref_idx[k]) for k in idx)
        lines.append(f"{name:<44}{t:>10.4f}{steps:>9d}{t / t_c:>19.2f}{err:>24.1e}")
    paper = Scenario()
    t_p, _ = _timed(lambda: simulate(paper), repeat)
    reached, steps, wall = cvodes_on_sign_law(paper, 1e-6, budget)
    lines += [
        (
            f"paper's sign law (63), (70): compiled ETDRK4 {t_p:.4f} s for T = {paper.simulation.T:g} s; "
            f"CVODES rtol 1e-6 reached t = {reached:g} s in {wall:.1f} s ({steps} steps, budget {budget:g} s)"
        ),
    ]
    if reached > 0:
        lines.append(
            f"  CVODES projected to T: {wall * paper.simulation.T / reached:.1f} s, "
            f"{wall * paper.simulation.T / reached / t_p:.0f} x the compiled loop"
        )
    return lines


def sweep_rates(n_runs: int) -> list[tuple[str, float]]:
    """Full paper runs per second: serial, every core (processes), a local Dask cluster."""
    import os
    import tempfile
    from pathlib import Path

    from wmrsab.sweep import timed_rate
    from wmrsab.sweep.spec import from_dict

    spec = {
        "monte_carlo": {
            "runs": n_runs,
            "seed": 0,
            "fields": {"robot.m_c": {"percent": 10}, "initial.q[0]": {"uniform": [-4, 4]}},
        }
    }
    sweep = from_dict(spec, "bench")
    cores = os.cpu_count() or 1
    rates = []
    with tempfile.TemporaryDirectory() as tmp:
        rates.append(("serial (1 process)", timed_rate(sweep, Path(tmp) / "serial", workers=1)))
        rates.append((f"all cores ({cores} processes)", timed_rate(sweep, Path(tmp) / "pool", workers=cores)))
        try:
            from distributed import LocalCluster
        except ImportError:
            return rates
        with LocalCluster(n_workers=cores, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
            rates.append(
                (
                    f"local Dask cluster ({cores} workers)",
                    timed_rate(sweep, Path(tmp) / "dask", scheduler=cluster.scheduler_address),
                )
            )
    return rates


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wmrsab.bench")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--rtol", type=float, default=1e-6, help="SciPy baseline tolerance")
    ap.add_argument("--sweep-runs", type=int, default=200, help="runs in the sweep throughput test (0: skip)")
    ap.add_argument("--peer-budget", type=float, default=20.0, help="wall seconds for CVODES on the sign law (0: skip)")
    args = ap.parse_args(argv)
    sc = Scenario()
    engine("auto")  # compile (or find) the library before timing
    t_c, r_c = _timed(lambda: simulate(sc), args.repeat)
    t_vm, _ = _timed(lambda: simulate(sc, backend="vm"), 1)
    t_sp, idx_sp = _timed(lambda: scipy_baseline(sc, args.rtol), 1)
    idx_c = r_c.indices  # type: ignore[attr-defined]
    print(f"paper run, T = {sc.simulation.T:g} s, ETDRK4 h = {sc.simulation.h:g} s (compiled: median of {args.repeat})")
    print(f"{'back end':<28}{'time (s)':>12}{'ratio to compiled':>20}")
    for name, t in (
        ("compiled C (one call)", t_c),
        ("CasADi virtual machine", t_vm),
        (f"SciPy RK45 rtol={args.rtol:g}", t_sp),
    ):
        print(f"{name:<28}{t:>12.4f}{t / t_c:>20.1f}")
    print("index agreement, SciPy vs compiled (relative):")
    for k in idx_c:
        print(
            f"  {k}: compiled {idx_c[k]:.6g}  scipy {idx_sp[k]:.6g}  rel diff {abs(idx_c[k] - idx_sp[k]) / abs(idx_sp[k]):.1e}"
        )
    if args.peer_budget > 0:
        print("the strongest peer, CasADi's CVODES, on the same generated loop:")
        for line in peer_table(args.repeat, args.peer_budget):
            print(line)
    if args.sweep_runs > 0:
        rates = sweep_rates(args.sweep_runs)
        print(f"sweep of {args.sweep_runs} full paper runs (T = {sc.simulation.T:g} s), including process start-up:")
        print(f"{'execution':<36}{'runs/s':>10}{'ratio to serial':>18}")
        for name, rate in rates:
            print(f"{name:<36}{rate:>10.1f}{rate / rates[0][1]:>18.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
