"""`nox -s bench`: one paper run (T = 100 s) as compiled code, CasADi VM and a SciPy baseline;
the default run's accuracy against a converged fixed step; the sampled controller and the exported
C (bench_export.py); the CVODES peer on the smoothed problem
and on the sign law; the 147 far starts; then sweep throughput (full runs per second) serial, on
every core, and on a local Dask cluster.

The SciPy baseline integrates the same model (generated/numpy_model.py, plain Python) with
solve_ivp RK45 (rtol 1e-6: its step is held near 2 ms by the electrical pole anyway, so a tighter
tolerance costs more without a better baseline; LSODA did not finish a paper run in 12 minutes in
our trial, stalled by the sign() switching). The table shows how closely its indices agree with
the compiled run's.
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import math
import statistics
import time
from dataclasses import dataclass
from typing import Any

from wmrsab._runtime.engine import engine
from wmrsab._runtime.generated import load_model
from wmrsab.result import indices_from_states, relative_change
from wmrsab.scenario import Scenario
from wmrsab.simulate import initial_state, parameter_vector, simulate


def _timed(fn, repeat: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def _timed_rounds(jobs: dict[str, Any], repeat: int) -> tuple[dict[str, float], dict[str, Any]]:
    """Median wall time of each job over `repeat` rounds, the jobs interleaved within each round:
    a slow spell of a shared machine then slows every row alike, and the ratios hold."""
    times: dict[str, list[float]] = {k: [] for k in jobs}
    outs: dict[str, Any] = {}
    for _ in range(repeat):
        for name, fn in jobs.items():
            t0 = time.perf_counter()
            outs[name] = fn()
            times[name].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}, outs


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
    return indices_from_states(sol.y.T, model.state, T)


SMOOTH = {"switching": "smooth", "friction_sign": "smooth"}


def _peer_jit() -> dict[str, Any]:
    """CVODES's right-hand side is JIT-compiled with the flags and the tanh of our own library:
    the rows then compare integrators, not compilers (-O1 and -O3 timed the same, measured)."""
    from wmrsab._runtime.compile import FAST_TANH, FLAGS

    flags = [f for f in FLAGS if f not in ("-fPIC", "-shared")] + ["-include", str(FAST_TANH)]
    return {"jit": True, "compiler": "shell", "jit_options": {"flags": flags, "verbose": False}}


def loop_graph(sc: Scenario):
    """The scenario's generated closed loop f(t, x, p, d) (its saved CasADi graph), symbols t, x, p
    of its sizes, and d for the paper's circle (no path data)."""
    import casadi as ca

    model = load_model()
    f = ca.Function.load(str(model.root / "casadi" / f"closed_loop_{sc.simulation.variant}.casadi"))
    t, x, p = ca.SX.sym("t"), ca.SX.sym("x", len(model.state)), ca.SX.sym("p", len(model.params))
    return f, t, x, p, ca.DM.zeros(len(model.reference_data))


def cvodes_peer(sc: Scenario, rtol: float):
    """CasADi's SUNDIALS CVODES on the generated closed loop (its expression graph, JIT-compiled with
    its exact Jacobian), from 0 to T in one call with the states at every sample time. Returns the
    integrator (built before any timing)."""
    import casadi as ca

    f, t, x, p, d0 = loop_graph(sc)
    dae = {"t": t, "x": x, "p": p, "ode": f(t, x, p, d0)}
    opts: dict[str, Any] = {
        **_peer_jit(),
        "reltol": rtol,
        "abstol": rtol * 1e-2,
        "max_num_steps": 10**7,
    }
    sim = sc.simulation
    grid = [sim.sample * k for k in range(1, round(sim.T / sim.sample) + 1)]  # the states at every sample, as ours
    return ca.integrator("cvodes", "cvodes", dae, 0.0, grid, opts)


def run_cvodes(F, sc: Scenario):
    """(the states at t = 0 and every sample, steps taken)."""
    import numpy as np

    x0 = initial_state(sc)
    out = F(x0=x0, p=parameter_vector(sc))
    return np.vstack([x0[None, :], np.asarray(out["xf"]).T]), int(F.stats()["nsteps"])


def index_errors(states, ref_states, names: tuple[str, ...]) -> tuple[float, float]:
    """The worst relative error of the index integrals J_e1..J_e4 against a reference on the same
    samples: at T (what the indices (77)-(80) report), and the largest over [0, T] (each against
    its final value), which errors that happen to cancel by T do not hide."""
    import numpy as np

    from wmrsab.result import INDEX_STATES

    j = [names.index(n) for n in INDEX_STATES]
    scale = np.abs(ref_states[-1, j])
    gap = np.abs(states[:, j] - ref_states[:, j]) / scale
    return float(gap[-1].max()), float(gap.max())


def cvodes_on_sign_law(sc: Scenario, rtol: float, budget: float) -> tuple[float, int, float]:
    """CVODES on the paper's discontinuous sign law, one second of simulated time per call, stopped
    after `budget` seconds of wall time: (simulated time reached, steps, wall time)."""
    import casadi as ca
    import numpy as np

    f, t, x, p, d0 = loop_graph(sc)
    t0 = ca.SX.sym("t0")
    # time shifted per call so that one integrator serves every interval [t0, t0 + 1]
    dae = {"t": t, "x": x, "p": ca.vertcat(p, t0), "ode": f(t + t0, x, p, d0)}
    opts: dict[str, Any] = {**_peer_jit(), "reltol": rtol, "abstol": rtol * 1e-2, "max_num_steps": 200_000}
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


FIXED = {"integrator": "fixed"}  # the fixed-step schedule of the earlier releases: 5 ms over 1 s, then 10 ms


@dataclass(frozen=True)
class _PeerRow:
    name: str
    time: float  # median wall time of the integration, s
    steps: int
    at_t: float  # worst index error at T
    running: float  # worst index error over [0, T]


def peer_table(repeat: int, budget: float) -> list[str]:
    """The compiled loop (adaptive and fixed step) against CVODES: smoothed switching (both
    converge) and the sign law. Every row's time is the integration to T with the states at the
    2,001 sample times; the compiled rows' whole simulate() (outputs, Python) is the last column."""

    from wmrsab.scenario import with_changes

    smooth = with_changes(Scenario(), {"simulation": SMOOTH})
    ref_states, _ = run_cvodes(cvodes_peer(smooth, 1e-11), smooth)  # a tight, independent reference
    names = load_model().state
    jobs: dict[str, Any] = {}
    for label, changes in (("compiled ETDRK4, adaptive (default)", {}), ("compiled ETDRK4, fixed step", FIXED)):
        sc = with_changes(smooth, {"simulation": changes})
        jobs[label] = _integration_only(sc)
        jobs[label + " simulate"] = lambda sc=sc: simulate(sc)
    for rtol in (1e-6, 1e-7, 1e-8, 1e-9):  # they bracket the adaptive default's accuracy
        F = cvodes_peer(smooth, rtol)
        jobs[f"CVODES rtol {rtol:g} (JIT, exact Jacobian)"] = lambda F=F: run_cvodes(F, smooth)
    times, outs = _timed_rounds(jobs, repeat)
    rows = []
    for label in jobs:
        if not label.endswith(" simulate"):
            states, steps = outs[label]
            rows.append(_PeerRow(label, times[label], steps, *index_errors(states, ref_states, names)))
    lines = [
        "smoothed switching and friction (tanh, eps 0.01), T = 100 s; reference: CVODES rtol 1e-11",
        "index error: the worst of J_e1..J_e4 relative to its final value, at T and the largest over [0, T]",
        (
            f"{'back end':<44}{'time (s)':>10}{'steps':>8}{'ratio to adaptive':>19}{'index error at T':>18}"
            f"{'over [0, T]':>13}{'simulate() (s)':>16}"
        ),
    ]
    ours = rows[0]
    for r in rows:
        t_sim = times.get(r.name + " simulate")
        lines.append(
            f"{r.name:<44}{r.time:>10.4f}{r.steps:>8d}{r.time / ours.time:>19.2f}{r.at_t:>18.1e}{r.running:>13.1e}"
            + (f"{'-':>16}" if t_sim is None else f"{t_sim:>16.4f}")
        )
    peer = [r for r in rows if r.name.startswith("CVODES")]
    for attr, what in (("at_t", "at T"), ("running", "over [0, T]")):
        error = getattr(ours, attr)
        matched = matched_time(error, [(getattr(r, attr), r.time) for r in peer])
        lines.append(
            f"CVODES at the adaptive default's index error {what} ({error:.1e}), log-log interpolated between its "
            "rows: "
            + (f"{matched:.4f} s, {matched / ours.time:.2f} x the adaptive default" if matched else "outside its rows")
        )
    paper = Scenario()
    t_p, (_, steps_p) = _timed(_integration_only(paper), repeat)
    reached, steps, wall = cvodes_on_sign_law(paper, 1e-6, budget)
    lines.append(
        f"paper's sign law (63), (70): compiled ETDRK4 (adaptive) {t_p:.4f} s for T = {paper.simulation.T:g} s "
        f"({steps_p} steps); CVODES rtol 1e-6 reached t = {reached:g} s in {wall:.1f} s ({steps} steps, "
        f"budget {budget:g} s)"
    )
    if reached > 0:
        lines.append(
            f"  CVODES projected to T: {wall * paper.simulation.T / reached:.1f} s, "
            f"{wall * paper.simulation.T / reached / t_p:.0f} x the compiled loop"
        )
    return lines


def matched_time(error: float, rows: list[tuple[float, float]]) -> float | None:
    """The time the (error, time) rows of one integrator take at `error`: log-log interpolation
    between the two rows that bracket it (None outside their range: never extrapolated)."""
    pts = sorted(rows)
    for (e0, t0), (e1, t1) in itertools.pairwise(pts):
        if e0 <= error <= e1 and e0 > 0:
            w = 0.0 if e1 == e0 else math.log(error / e0) / math.log(e1 / e0)
            return math.exp(math.log(t0) + w * math.log(t1 / t0))
    return None


def _integration_only(sc: Scenario):
    """A callable that integrates sc over [0, T] in compiled code with the states at the sample
    times (what the CVODES rows do too): (states, steps taken)."""
    from wmrsab.reference import build
    from wmrsab.simulate import integrate

    def run():
        states, _, _, _, extra = integrate(sc, "auto", build(sc))
        return states, int(extra["steps_accepted"])

    return run


def paper_accuracy(repeat: int) -> list[str]:
    """The paper run (sign law) at the defaults: its time and every index against a converged
    fixed-step reference (h = 0.25 ms), and its change when rtol and atol are divided by 10."""
    from wmrsab.scenario import with_changes

    paper = Scenario()
    ref = simulate(with_changes(paper, {"simulation": {"integrator": "fixed", "h": 2.5e-4, "h_start": 2.5e-4}}))
    t_p, r = _timed(lambda: simulate(paper), repeat)
    sim = paper.simulation
    tight = simulate(with_changes(paper, {"simulation": {"rtol": sim.rtol / 10, "atol": sim.atol / 10}}))
    lines = [
        (
            f"paper run (sign law, T = {sim.T:g} s) at the defaults: simulate() {t_p:.4f} s (median of {repeat}), "
            f"{r.extra['steps_accepted']} steps + {r.extra['steps_rejected']} rejected, smallest "
            f"{r.extra['h_smallest']:.3g} s"
        ),
        f"{'index':<8}{'adaptive':>14}{'fixed h = 0.25 ms':>20}{'rel. error':>12}{'rtol/10 change':>16}",
    ]
    error, change = relative_change(r.indices, ref.indices), relative_change(r.indices, tight.indices)
    for k in r.indices:
        lines.append(f"{k:<8}{r.indices[k]:>14.7g}{ref.indices[k]:>20.7g}{error[k]:>12.1e}{change[k]:>16.1e}")
    return lines


def far_starts() -> list[tuple[float, float, float]]:
    """147 starts up to 8 m from the reference's start: x in [-6, 10], y in [-8, 8] (7 x 7), three
    headings (also the tests' grid)."""
    import itertools

    import numpy as np

    xs, ys = np.linspace(-6, 10, 7), np.linspace(-8, 8, 7)
    return [(float(x), float(y), th) for x, y, th in itertools.product(xs, ys, (0.0, 2 * np.pi / 3, 4 * np.pi / 3))]


def far_start_grid() -> list[str]:
    """The far starts, adaptive and at the fixed steps that diverged before (25 ms) or held (10 ms)."""
    from wmrsab.scenario import with_changes

    starts = far_starts()
    lines = [f"{len(starts)} far starts (x in [-6, 10], y in [-8, 8], three headings), T = 100 s:"]
    for label, sim in (
        ("adaptive (default)", {}),
        ("fixed h = 25 ms", {"integrator": "fixed", "h": 0.025, "h_start": 0.025, "refine_on_divergence": False}),
        ("fixed h = 10 ms", {"integrator": "fixed", "refine_on_divergence": False}),
    ):
        t0, diverged = time.perf_counter(), 0
        for x, y, th in starts:
            r = simulate(with_changes(Scenario(), {"initial": {"q": [x, y, th]}, "simulation": sim}))
            diverged += r.status != "ok"
        lines.append(f"  {label:<22} diverged {diverged:>3} of {len(starts)}, {time.perf_counter() - t0:6.2f} s in all")
    return lines


def _sweep(n_runs: int):
    from wmrsab.sweep.spec import from_dict

    fields = {"robot.m_c": {"percent": 10}, "initial.q[0]": {"uniform": [-4, 4]}}
    return from_dict({"monte_carlo": {"runs": n_runs, "seed": 0, "fields": fields}}, "bench")


def sweep_rates(n_runs: int) -> list[tuple[str, int, float]]:
    """Full paper runs per second, from process start: serial, every core (processes; also with
    five times the runs, where the pool's start-up weighs less), a local Dask cluster."""
    import os
    import tempfile
    from pathlib import Path

    from wmrsab.sweep import timed_rate

    sweep, many = _sweep(n_runs), _sweep(5 * n_runs)
    cores = os.cpu_count() or 1
    rates = []
    with tempfile.TemporaryDirectory() as tmp:
        rates.append(("serial (1 process)", n_runs, timed_rate(sweep, Path(tmp) / "serial", workers=1)))
        pool = f"all cores ({cores} processes)"
        rates.append((pool, n_runs, timed_rate(sweep, Path(tmp) / "pool", workers=cores)))
        rates.append((pool, 5 * n_runs, timed_rate(many, Path(tmp) / "pool5", workers=cores)))
        try:
            from distributed import LocalCluster
        except ImportError:
            return rates
        with LocalCluster(n_workers=cores, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
            rates.append(
                (
                    f"local Dask cluster ({cores} workers)",
                    n_runs,
                    timed_rate(sweep, Path(tmp) / "dask", scheduler=cluster.scheduler_address),
                )
            )
    return rates


def _check_matched_time() -> None:
    """matched_time on a power law t = c e^-k: exact between rows, None outside them (it was a unit
    test while this file lived in the package; the benchmark now checks it before it relies on it)."""
    rows = [(e, 3.0 * e**-0.1) for e in (1e-4, 1e-6, 1e-8)]
    for e in (1e-4, 3e-5, 1e-6, 2e-7, 1e-8):
        got = matched_time(e, rows[::-1])
        assert got is not None and abs(got / (3.0 * e**-0.1) - 1) < 1e-12, e
    assert matched_time(2e-4, rows) is None and matched_time(1e-9, rows) is None


def sampled_table(repeat: int) -> list[str]:
    """The paper run with the discrete controller at 1 kHz and 100 Hz against the continuous run,
    interleaved in one process (issue 24 aims at <= 2x the continuous time at 1 kHz)."""
    from wmrsab.scenario import paper_scenario

    jobs = {
        "continuous law": lambda: simulate(paper_scenario()),
        "sampled, 1 kHz": lambda: simulate(paper_scenario(controller={"period": 1e-3})),
        "sampled, 100 Hz": lambda: simulate(paper_scenario(controller={"period": 1e-2})),
    }
    times, outs = _timed_rounds(jobs, repeat)
    base = times["continuous law"]
    lines = [
        f"the discrete controller (derive/sampled.py) on the paper run, median of {repeat}, interleaved:",
        f"{'loop':<20}{'time (s)':>10}{'ratio':>8}{'steps':>10}{'updates':>10}  e1",
    ]
    for name, t in times.items():
        r = outs[name]
        lines.append(
            f"{name:<20}{t:>10.4f}{t / base:>8.2f}{r.extra['steps_accepted']:>10d}{r.extra.get('updates', 0):>10d}"
            f"  {r.indices['e1']:.6g}"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    _check_matched_time()
    ap = argparse.ArgumentParser(prog="python benchmarks/bench.py")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--rtol", type=float, default=1e-6, help="SciPy baseline tolerance")
    ap.add_argument("--sweep-runs", type=int, default=200, help="runs in the sweep throughput test (0: skip)")
    ap.add_argument("--peer-budget", type=float, default=20.0, help="wall seconds for CVODES on the sign law (0: skip)")
    ap.add_argument("--no-grid", dest="grid", action="store_false", help="skip the 147 far starts")
    args = ap.parse_args(argv)
    sc = Scenario()
    engine("auto")  # compile (or find) the library before timing
    t_c, r_c = _timed(lambda: simulate(sc), args.repeat)
    t_vm, _ = _timed(lambda: simulate(sc, backend="vm"), 1)
    t_sp, idx_sp = _timed(lambda: scipy_baseline(sc, args.rtol), 1)
    idx_c = r_c.indices  # type: ignore[attr-defined]
    sim = sc.simulation
    print(
        f"paper run, T = {sim.T:g} s, adaptive ETDRK4 (h_max = {sim.h_max:g} s, rtol = {sim.rtol:g}, "
        f"atol = {sim.atol:g}; compiled: median of {args.repeat})"
    )
    print(f"{'back end':<28}{'time (s)':>12}{'ratio to compiled':>20}")
    for name, t in (
        ("compiled C (one call)", t_c),
        ("CasADi virtual machine", t_vm),
        (f"SciPy RK45 rtol={args.rtol:g}", t_sp),
    ):
        print(f"{name:<28}{t:>12.4f}{t / t_c:>20.1f}")
    print("index agreement, SciPy vs compiled (relative):")
    for k in idx_sp:  # (77)-(80); the compiled run's further indices (e2_wrapped) have no SciPy counterpart
        print(
            f"  {k}: compiled {idx_c[k]:.6g}  scipy {idx_sp[k]:.6g}  rel diff {abs(idx_c[k] - idx_sp[k]) / abs(idx_sp[k]):.1e}"
        )
    for line in paper_accuracy(args.repeat):
        print(line)
    for line in sampled_table(args.repeat):
        print(line)
    from bench_export import export_table  # beside this file

    for line in export_table(args.repeat):
        print(line)
    if args.peer_budget > 0:
        print("the strongest peer, CasADi's CVODES, on the same generated loop:")
        for line in peer_table(args.repeat, args.peer_budget):
            print(line)
    if args.grid:
        for line in far_start_grid():
            print(line)
    if args.sweep_runs > 0:
        rates = sweep_rates(args.sweep_runs)
        print(f"sweeps of full paper runs (T = {sc.simulation.T:g} s), counted from process start:")
        print(f"{'execution':<36}{'runs':>7}{'runs/s':>10}{'ratio to serial':>18}")
        for name, n, rate in rates:
            print(f"{name:<36}{n:>7d}{rate:>10.1f}{rate / rates[0][2]:>18.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
