"""nox -s bench-tune: the tuner against random search at equal budget (three seeds), the tune's
throughput against a plain sweep of the same runs, and the wall time of the report's tune.

All on the report's spec (wmrsab/report/tuning.py = examples/tune-actuator-limit.toml): the six
starts of (76), U_max = 40 V, saturation on, 300 trials of 6 full 100 s runs each.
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    base = replace(report_spec(), trials=args.trials, baseline=False, mujoco=False)
    n_cases = len(base.cases)
    tmp = Path(tempfile.mkdtemp(prefix="wmrsab-bench-tune-"))
    print(f"# bench-tune: {args.trials} trials x {n_cases} cases (100 s runs), {args.workers} workers\n")
    print("## Tuner (TPE) against random search, equal budget\n")
    print("| seed | sampler | feasible trials | best feasible mean e1 | search time (s) | case-runs/s |")
    print("|---|---|---|---|---|---|")
    results: dict[str, list[float]] = {"tpe": [], "random": []}
    feasible: dict[str, list[int]] = {"tpe": [], "random": []}
    first_tpe = None
    for seed in args.seeds:
        for sampler in ("tpe", "random"):
            spec = replace(base, seed=seed, sampler=sampler)
            trials, secs = search(spec, tmp / f"{sampler}-{seed}", args.workers)
            best = best_value(trials)
            n_ok = sum(verdict_of(t).get("status") == "ok" for t in trials)
            results[sampler].append(best)
            feasible[sampler].append(n_ok)
            rate = len(trials) * n_cases / secs
            if sampler == "tpe" and first_tpe is None:
                first_tpe = (spec, trials, rate)
            print(f"| {seed} | {sampler} | {n_ok} / {len(trials)} | {best:.4g} | {secs:.1f} | {rate:.1f} |")
    tpe, rnd = results["tpe"], results["random"]
    found = [b for b in rnd if math.isfinite(b)]
    print(
        f"\nMean over {len(args.seeds)} seeds: TPE best {sum(tpe) / len(tpe):.4g} with "
        f"{sum(feasible['tpe']) / len(tpe):.1f} feasible trials; random search found a feasible candidate in "
        f"{len(found)} of {len(rnd)} seeds"
        + (f" (mean best {sum(found) / len(found):.4g})" if found else "")
        + f", {sum(feasible['random']) / len(rnd):.1f} feasible trials on average."
    )
    wins = sum(1 for a, b in zip(tpe, rnd) if math.isfinite(a) and (not math.isfinite(b) or a < b))
    print(f"TPE better in {wins} of {len(tpe)} seeds.")
    margins = [b / a - 1 for a, b in zip(tpe, rnd) if math.isfinite(a) and math.isfinite(b)]
    if margins:
        print("Where both found one, random's best is " + ", ".join(f"{m:+.1%}" for m in margins) + " of TPE's.")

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
