"""nox -s bench-tune: the samplers at equal budget (three seeds): CMA-ES alone, TPE, random, CMA-ES
with a Nelder-Mead polish in the same budget (the default pipeline: trials then trials // 4 polish
evaluations, here 240 + 60), and a plain Nelder-Mead from the base's gains;
the tune's throughput against a plain sweep of the same runs; the wall time of the report's tune.

The samplers on the nominal problem of issue 31 (the six starts of (76), the nominal plant, U_max =
40 V on the peak at every step, saturation on, eight gains, 300 trials of 6 full 100 s runs: 1,800
case-runs); the whole tune on the report's spec (examples/tune-actuator-limit.toml, with traction and
model draws).
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from wmrsab.report.tuning import spec as report_spec
from wmrsab.sweep.run import timed_rate
from wmrsab.sweep.spec import Sweep
from wmrsab.tune import run
from wmrsab.tune.polish import polish
from wmrsab.tune.study import TUNER, Candidate, Folder, best_value, case_runs, run_study, verdict_of


def search(spec, folder: Path, workers: int) -> tuple[list, float]:
    """One study of spec.trials trials into a fresh folder: its trials and the wall time."""
    shutil.rmtree(folder, ignore_errors=True)
    f = Folder(folder, spec)
    try:
        t0 = time.perf_counter()
        study = run_study(f.storage(), spec, TUNER, spec.trials, workers=workers, scheduler=None)
        return study.get_trials(deepcopy=False), time.perf_counter() - t0
    finally:
        f.close()


def same_runs_as_a_sweep(spec, trials, folder: Path, workers: int) -> float:
    """Runs per second of a plain sweep of exactly the case runs the tune made."""
    cands = [Candidate(t.number, dict(t.params)) for t in trials]
    runs = case_runs(spec, cands)
    scenarios = tuple(sc for _, sc in runs)
    sweep = Sweep("bench", spec.base, (), tuple({} for _ in scenarios), scenarios, "bench-tune-sweep", ("grid",))
    shutil.rmtree(folder, ignore_errors=True)
    return timed_rate(sweep, folder, workers=workers)


# the search space of issue 31's problem: a decade or more around Table 3 (the report's tune, with
# the current limit, reaches lower gamma, k3, kb and kc)
GAINS = {
    "gains.k1": (0.05, 5.0),
    "gains.k2": (0.05, 5.0),
    "gains.k3": (1.0, 300.0),
    "gains.gamma": (10.0, 5000.0),
    "gains.rho": (0.001, 1.0),
    "gains.ka": (0.01, 2.0),
    "gains.kb": (0.5, 50.0),
    "gains.kc": (0.5, 50.0),
}


def nominal_spec():
    """Six starts, nominal plant, 40 V, saturation on (no current limit), eight gains."""
    from wmrsab.tune import from_dict

    data = {
        "base": {"simulation": {"saturation": True}},
        "cases": {"starts": "paper-76"},
        "search": {k: {"low": lo, "high": hi, "log": True} for k, (lo, hi) in GAINS.items()},
        "objective": {"minimize": ["e1"], "aggregate": "mean"},
        "constraints": {"peak_abs_U": "U_max", "diverged": False, "settled_by": 100.0},
        "tune": {"trials": 300, "batch": 24, "seed": 0, "polish": 0},
    }
    return from_dict(data, "the nominal problem (bench-tune)")


METHODS = ("cmaes + polish (default)", "cmaes alone", "tpe", "random", "nelder-mead")
POLISH = 60  # evaluations of the polish (of the same budget): the default's trials // 4 of 240 trials
cmaes_best: dict[int, object] = {}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--samplers-only", action="store_true", help="only the sampler table")
    args = ap.parse_args()
    base = replace(nominal_spec(), trials=args.trials, baseline=False, mujoco=False, polish=0)
    n_cases = len(base.cases)
    tmp = Path(tempfile.mkdtemp(prefix="wmrsab-bench-tune-"))
    print(f"# bench-tune: {args.trials} trials x {n_cases} cases (100 s runs), {args.workers} workers\n")
    print("## Samplers at equal budget (case-runs), best verified-grade mean e1 (feasible on the analytic plant)\n")
    print("| seed | method | feasible evaluations | best feasible mean e1 | time (s) |")
    print("|---|---|---|---|---|")
    budget = args.trials  # evaluations of a candidate (each runs every case)
    results: dict[str, list[float]] = {m: [] for m in METHODS}
    first_tpe = None
    for seed in args.seeds:
        for method in METHODS:
            t0 = time.perf_counter()
            if method in ("cmaes alone", "tpe", "random"):
                sampler = method.split()[0]
                spec = replace(base, seed=seed, sampler=sampler, batch=10 if sampler == "cmaes" else base.batch)
                trials, secs = search(spec, tmp / f"{method}-{seed}", args.workers)
                best = best_value(trials)
                n_ok = sum(verdict_of(t).get("status") == "ok" for t in trials)
                if method == "tpe" and first_tpe is None:
                    first_tpe = (spec, trials, len(trials) * n_cases / secs)
                if sampler == "cmaes":
                    cmaes_best[seed] = min(
                        (t for t in trials if verdict_of(t).get("status") == "ok"),
                        key=lambda t: verdict_of(t)["objectives"][0],
                        default=None,
                    )
            elif method == "cmaes + polish (default)":  # the CMA-ES budget less the polish's, then the polish
                spec = replace(base, seed=seed, sampler="cmaes", batch=10, trials=budget - POLISH)
                trials, _ = search(spec, tmp / f"cp-{seed}", args.workers)
                ok = [t for t in trials if verdict_of(t).get("status") == "ok"]
                start = min(ok, key=lambda t: verdict_of(t)["objectives"][0]) if ok else None
                if start is None:
                    best, n_ok = math.nan, 0
                else:
                    _, v = polish(spec, dict(start.params), POLISH)
                    best, n_ok = v.objectives[0], len(ok)
            else:  # Nelder-Mead from the base's gains, the same penalty, the whole budget
                _, v = polish(base, base.base_params(), budget)
                best, n_ok = (v.objectives[0] if v.feasible else math.nan), int(v.feasible)
            secs = time.perf_counter() - t0
            results[method].append(best)
            print(f"| {seed} | {method} | {n_ok} | {best:.4g} | {secs:.1f} |")
    print()
    print("| method | median best mean e1 | worst | seeds with a feasible candidate |\n|---|---|---|---|")
    for method, vals in results.items():
        found = sorted(v for v in vals if math.isfinite(v))
        med = found[len(found) // 2] if found else math.nan
        print(f"| {method} | {med:.4g} | {max(found) if found else math.nan:.4g} | {len(found)} of {len(vals)} |")

    if args.samplers_only:
        shutil.rmtree(tmp, ignore_errors=True)
        return
    print("\n## Throughput: the tune's case-runs against a plain sweep of the same runs\n")
    spec, trials, tune_rate = first_tpe
    sweep_rate = same_runs_as_a_sweep(spec, trials, tmp / "sweep", args.workers)
    print("| | case-runs/s |\n|---|---|")
    print(f"| tune (seed {spec.seed}, ask + tell + journal) | {tune_rate:.1f} |")
    print(f"| plain sweep of the same {len(trials) * n_cases} runs | {sweep_rate:.1f} |")
    print(f"\nOptimiser overhead: {1 - tune_rate / sweep_rate:.1%} of the sweep's rate (target <= 20 %).")

    print("\n## The report's tune, whole (random baseline, verification, MuJoCo, figures)\n")
    t0 = time.perf_counter()
    run(replace(report_spec()), tmp / "report-tune", workers=args.workers)
    print(f"Wall time: {time.perf_counter() - t0:.1f} s on {os.cpu_count()} cores (aim <= 120 s).")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
