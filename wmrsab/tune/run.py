"""tune(spec, out): search, verify, and write best.toml, trials.parquet, the figures and tune.md."""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from wmrsab.errors import ScenarioError, WmrsabError
from wmrsab.sweep.run import SweepWorkerLost
from wmrsab.sweep.workers import scheduler_address
from wmrsab.tune import output, report
from wmrsab.tune.judge import Verdict
from wmrsab.tune.spec import TuneSpec, check_budget, load_spec
from wmrsab.tune.study import RANDOM, TUNER, Candidate, Folder, Progress, best_value, evaluate, open_study, run_study
from wmrsab.tune.verify import Check, select, within_drive


class NoFeasibleCandidate(WmrsabError):
    """The tune ran, but no trial met the constraints (or none survived the refined re-run)."""

    exit_code = 6
    outcome: Any = None


@dataclass
class Outcome:
    spec: TuneSpec
    frame: Any
    base: Verdict
    checks: list[Check]
    best: Check | None
    random_best: float
    seconds: float
    mujoco: str = ""
    views: str = ""  # what Optuna's views show, or why they were not drawn (tune.md)
    files: list[Path] = field(default_factory=list)

    @property
    def base_label(self) -> str:
        return "Table 3" if self.spec.base.gains == type(self.spec.base.gains)() else "base"


def tune(spec: TuneSpec | str | Path, out: str | Path, **options: Any) -> Any:
    """Run (or resume) a tune into out; return its trials as a pandas DataFrame (trials.parquet).

    Args:
        spec: a `TuneSpec` or the path of a spec file.
        out: the folder: `journal.log` (the Optuna study), `trials.parquet`, `best.toml`, `tune.md`,
            the figures.
        **options: as for `run`: trials, workers, scheduler, progress.

    Returns:
        Every trial of both studies (tuner and random baseline): searched fields, objectives,
        `violation_<constraint>`, status, per-case metrics, the verification.

    Raises:
        NoFeasibleCandidate: no trial met the constraints, or none passed the verification (exit 6;
            its `outcome` holds what was tried).

    Example:
        >>> trials = tune("examples/tune-actuator-limit.toml", "tune-out", trials=48)  # doctest: +SKIP
        >>> trials[trials["status"] == "ok"].sort_values("mean_e1").head()  # doctest: +SKIP"""
    return run(spec, out, **options).frame


def run(
    spec: TuneSpec | str | Path,
    out: str | Path,
    *,
    trials: int | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Progress | None = None,
) -> Outcome:
    """Run (or resume) a tune into out: the search, the verification of its candidates, the polish,
    and everything it writes.

    Args:
        spec: a `TuneSpec` or the path of a spec file.
        out: the output folder (a rerun resumes from its journal; another spec there is refused).
        trials: the budget instead of the spec's `[tune] trials` (larger than before: extends it).
        workers: local worker processes (default: every core).
        scheduler: a Dask scheduler address to run the cases on.
        progress: called as batches finish (the CLI's progress bar).

    Returns:
        The `Outcome`: the trials frame, the base's verdict, every verification check, the best
        candidate, the files written.

    Raises:
        NoFeasibleCandidate: no reportable candidate (exit 6).
        ScenarioError: bad spec or options (exit 2).
        SweepWorkerLost: a worker died (the finished trials are saved; rerun to resume).

    Example:
        >>> outcome = run("examples/tune-pareto.toml", "tune-pareto", trials=48)  # doctest: +SKIP
        >>> outcome.best.params  # doctest: +SKIP
    """
    if not isinstance(spec, TuneSpec):
        spec = load_spec(spec)
    if trials is not None:
        if trials < 1:
            raise ScenarioError(f"--trials must be >= 1, got {trials}")
        check_budget(spec.source, trials, len(spec.cases))
        spec = replace(spec, trials=trials)
    if scheduler is not None:
        scheduler_address(scheduler)
    out = Path(out)
    workers = workers or os.cpu_count() or 1
    folder = Folder(out, spec)
    try:
        return _run(spec, out, folder, workers, scheduler, progress)
    finally:
        folder.close()


def _search(spec: TuneSpec, out: Path, storage, workers: int, scheduler, progress) -> dict[str, Any]:
    studies: dict[str, Any] = {}
    kinds = [TUNER] + ([RANDOM] if spec.baseline and spec.sampler != "random" else [])
    try:
        for kind in kinds:
            studies[kind] = open_study(storage, spec, kind)
            run_study(storage, spec, kind, spec.trials, workers=workers, scheduler=scheduler, progress=progress)
    except (KeyboardInterrupt, SweepWorkerLost) as exc:
        frame = output.trials_frame(spec, studies)
        if len(frame):
            output.write_trials(frame, out)
        if isinstance(exc, SweepWorkerLost):
            raise SweepWorkerLost(
                f"{exc}; {len(frame)} finished trials are saved in {out}; rerun the same command to resume"
            ) from None
        raise
    return studies


def _run(spec: TuneSpec, out: Path, folder: Folder, workers: int, scheduler, progress) -> Outcome:
    t0 = time.perf_counter()
    storage = folder.storage()
    base = next(v for _, v in evaluate(spec, [Candidate(0, None)], workers, scheduler))
    studies = _search(spec, out, storage, workers, scheduler, progress)
    trials = studies[TUNER].get_trials(deepcopy=False)
    checks = select(spec, trials, workers, scheduler)
    frame = output.trials_frame(spec, studies, {c.number: c for c in checks})
    output.write_trials(frame, out)
    best = next((c for c in checks if c.passed and _reportable(spec, c)), None)
    if best is not None and spec.polish:
        polished = _polish(spec, best, workers, scheduler)
        if polished is not None:
            checks.append(polished)
            if polished.passed and polished.objectives[0] < best.objectives[0]:
                best = polished
    random_best = math.nan
    if RANDOM in studies:
        random_best = best_value(studies[RANDOM].get_trials(deepcopy=False))
    outcome = Outcome(spec, frame, base, checks, best, random_best, time.perf_counter() - t0)
    if best is None:
        report.write_failure(outcome, out)
        exc = NoFeasibleCandidate(_no_feasible(spec, frame, checks, out))
        exc.outcome = outcome  # what was tried (the report shows a candidate refused on MuJoCo)
        raise exc
    report.write(outcome, out)
    return outcome


def _reportable(spec: TuneSpec, c: Check) -> bool:
    """With two objectives best.toml is a verified front point within every case's U_max (the front's
    lowest-e1 end may ask a 40 V drive for kilovolts when the spec does not constrain the voltage)."""
    return len(spec.minimize) == 1 or within_drive(spec, c.refined.cases)


POLISHED = -1  # the number of the polished candidate's Check (it is no trial of the study)


def _polish(spec: TuneSpec, best: Check, workers: int, scheduler) -> Check | None:
    """Nelder-Mead from the best verified candidate (tune/polish.py), then verified like it; None
    when it found no better feasible point (the best, already verified, stays: nothing new to run)."""
    from wmrsab.tune.polish import polish
    from wmrsab.tune.verify import check

    params, verdict = polish(spec, dict(best.params or {}), spec.polish)
    if params == best.params:
        return None
    (c,) = check(spec, [(Candidate(POLISHED, params), verdict.objectives)], workers, scheduler)
    return c


def _no_feasible(spec: TuneSpec, frame, checks: list[Check], out: Path) -> str:
    tuner = frame[frame["study"] == TUNER]
    if any(c.passed for c in checks):  # two objectives: the verified front asks more than U_max
        peaks = [max(float(r["peak_abs_U"]) for r in c.refined.cases) for c in checks if c.passed]
        u_max = max(case.scenario.motor.U_max for case in spec.cases)
        return (
            f"no point of the verified Pareto front stays within each case's U_max (the lowest peak demanded "
            f'|U| on it: {min(peaks):.4g} V, U_max {u_max:g} V): add [constraints] peak_abs_U = "U_max" or '
            f"widen [search]; the front is in {out / 'tune.md'}"
        )
    if checks:
        c = checks[0]
        return (
            f"no feasible trial of {len(tuner)} passed the verification (best: trial {c.number}, {c.reason}); "
            f"see {out / 'tune.md'}"
        )
    cols = [c for c in frame if c.startswith("violation_")]
    # the same ranking as tune.md's least-violating table: the excesses relative to their limits
    ranked = report.excess(spec, tuner).dropna() if cols else tuner["trial"].iloc[:0]
    if not len(ranked):
        return f"no trial finished; see {out}"
    row = tuner.loc[ranked.idxmin()]
    what = ", ".join(f"{c[len('violation_') :]} {row[c]:+.3g}" for c in cols if row[c] > 0)
    return (
        f"no feasible trial in {len(tuner)} (least violating: trial {int(row['trial'])}, {what}); "
        f"widen [search] or relax [constraints]; trials in {out / 'trials.parquet'}"
    )
