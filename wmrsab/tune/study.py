"""The search: Optuna studies in a journal file in DIR, candidates asked in batches and run, every
case of every candidate, on every core (or a Dask cluster) through the sweep machinery.

DIR/tune.json       the spec's digest (another spec in the same DIR is refused)
DIR/journal.log     Optuna's journal: every trial, its parameters, values and case rows
DIR/.lock           one tune per folder

Resuming: a trial that was asked but not told when the last process stopped (a kill, a dead
worker) is run again under its own number with its own parameters; the next batch is asked while
the current one runs, always in the same state of the study, and each trial's sampler is seeded
from the spec's seed and the trial's number, so a resumed tune asks what an uninterrupted one
would have asked (see _Pipeline).
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import threading
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab import folder
from wmrsab.errors import DamagedFile, ScenarioError, WmrsabError
from wmrsab.readback import Shape, read_json, read_json_lines, refuse
from wmrsab.tune.judge import Verdict, judge, violation_scale
from wmrsab.tune.spec import TuneSpec

TUNER, RANDOM = "tuner", "random"
Progress = Callable[[str, int, int, float], None]  # study, done, total, best feasible objective


def _optuna():
    try:
        import optuna
    except ImportError:
        raise WmrsabError(
            "wmrsab tune needs Optuna, a dependency of wmrsab: reinstall wmrsab (pip install optuna)"
        ) from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


class Folder:
    """DIR: the spec's digest, the lock, the journal."""

    def __init__(self, out: Path, spec: TuneSpec) -> None:
        self.out = out
        folder.create(out)
        self._held = folder.lock(out, "tune")
        meta = out / "tune.json"
        if meta.exists():
            try:
                old = read_json(meta, TUNE_META)
            except DamagedFile:
                self.close()
                raise
            if old["digest"] != spec.digest:
                self.close()
                raise ScenarioError(f"{out}: holds a tune of a different spec ({old.get('source')}); use another --out")
        else:
            folder.atomic_write(meta, json.dumps({"digest": spec.digest, "source": spec.source}, indent=1) + "\n")
        self.journal = out / "journal.log"
        self.spec = spec

    def close(self) -> None:
        self._held.close()

    def storage(self):
        """The journal, repaired after a kill: a last line cut short is dropped and a lock left by a
        dead process removed (this process holds the folder's lock, so no other writer exists)."""
        optuna = _optuna()
        from optuna.storages.journal import JournalFileBackend

        if self.journal.exists():
            data = self.journal.read_bytes()
            keep = data.rfind(b"\n") + 1  # a last line cut short by a kill
            if keep < len(data):
                with self.journal.open("r+b") as fh:
                    fh.truncate(keep)
            ops = read_json_lines(self.journal, JOURNAL_OP)
            _check_trial_ids(self.journal, ops)
            cut = _before_an_unfinished_ask(ops, len(self.spec.search))
            if cut < len(ops):  # the bytes read above, less the cut-short last line: the lines just checked
                lines = data[:keep].splitlines(keepends=True)
                with self.journal.open("r+b") as fh:
                    fh.truncate(sum(len(line) for line in lines[:cut]))
        for stale in self.out.glob("journal.log.lock*"):
            stale.unlink(missing_ok=True)
        storage = optuna.storages.JournalStorage(JournalFileBackend(str(self.journal)))
        try:  # Optuna replays the journal here: a line it cannot apply stops it with an assertion
            storage.get_all_studies()
        except Exception as exc:  # noqa: BLE001 (Optuna raises what its replay meets; the cause is the file)
            raise _damaged(self.journal, f"Optuna cannot replay it: {type(exc).__name__}: {exc}") from None
        return storage


TUNE_META = Shape(
    {"type": "object", "properties": {"digest": {"type": "string"}, "source": {"type": ["string", "null"]}},
     "required": ["digest"]},
    "remove the folder or use another --out",
)  # fmt: skip
JOURNAL_OP = Shape(  # optuna.storages.journal JournalOperation: CREATE_STUDY (0) .. SET_TRIAL_SYSTEM_ATTR (9)
    {"type": "object", "properties": {"op_code": {"type": "integer", "minimum": 0, "maximum": 9},
     "worker_id": {"type": "string"}}, "required": ["op_code", "worker_id"]},
    "a tune cannot resume from it: move it away to start the study over (trials.parquet keeps the trials "
    "computed so far)",
)  # fmt: skip


def _damaged(journal: Path, why: str) -> DamagedFile:
    return refuse(journal, why, JOURNAL_OP.remedy)


_CREATE_TRIAL, _SET_TRIAL_PARAM = 4, 5  # optuna.storages.journal JournalOperation codes


def _check_trial_ids(journal: Path, ops: list[dict[str, Any]]) -> None:
    """Every operation on a trial names one created before it (Optuna's replay skips one that does
    not, silently: a line that is not what the tune wrote)."""
    created = 0
    for n, op in enumerate(ops, 1):
        if op["op_code"] == _CREATE_TRIAL:
            created += 1
        elif "trial_id" in op and not (isinstance(op["trial_id"], int) and 0 <= op["trial_id"] < created):
            raise _damaged(journal, f"line {n}, trial_id: {op['trial_id']!r} names no trial created before it")


def _before_an_unfinished_ask(ops: list[dict[str, Any]], n_params: int) -> int:
    """How many of the journal's operations to keep without an ask that a kill -9 cut short: Optuna
    writes a new trial and then its parameters one line each, so a kill between them leaves a trial
    with only some. When the journal ends with such a trial (its lines only), dropping them restores
    the state before that ask, and the resumed tune asks it again with the same seed: the same
    parameters."""
    creates = [i for i, op in enumerate(ops) if op["op_code"] == _CREATE_TRIAL]
    if not creates:
        return len(ops)
    last, trial_id = creates[-1], len(creates) - 1  # the journal numbers trials in creation order
    after = ops[last + 1 :]
    if any(op.get("trial_id") != trial_id for op in after):
        return len(ops)  # another trial written after it: not a cut-short ask
    params = ops[last].get("params")
    given = (len(params) if isinstance(params, dict) else 0) + sum(op["op_code"] == _SET_TRIAL_PARAM for op in after)
    return len(ops) if given >= n_params else last


@contextlib.contextmanager
def journal_write():
    """Ctrl-C waits until the journal is written: Optuna's file lock, interrupted inside, raises
    its own error and leaves a half-released lock (seen in a test)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    old = signal.signal(signal.SIGINT, lambda sig, frame: caught.append(sig))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if caught:
        raise KeyboardInterrupt


def distributions(spec: TuneSpec) -> dict[str, Any]:
    from optuna.distributions import FloatDistribution, IntDistribution

    return {
        s.name: IntDistribution(int(s.low), int(s.high), log=s.log)
        if s.integer
        else FloatDistribution(s.low, s.high, log=s.log)
        for s in spec.search
    }


def _constraints_of(trial) -> list[float]:
    a = verdict_of(trial)
    return list((a.get("sampler_violations") or a.get("violations", {})).values()) or [0.0]


def sampler(spec: TuneSpec, kind: str, number: int):
    """The sampler that asks trial `number` (seeded from the spec's seed and the number)."""
    optuna = _optuna()
    # hashed, not an arithmetic sequence of seeds: TPE from seeds s + 7919 n found no feasible
    # candidate in 300 trials on the report's spec where hashed seeds found 112 (measured)
    seed = int(np.random.SeedSequence([spec.seed, number, 0 if kind == TUNER else 1]).generate_state(1)[0] % 2**31)
    if kind == RANDOM or spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if spec.sampler == "cmaes":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # x0 and the seed: Optuna warns about nothing we rely on
            return optuna.samplers.CmaEsSampler(
                x0=spec.base_params() if spec.base_in_bounds() else None, seed=seed, n_startup_trials=0,
                popsize=max(spec.batch, 2),  # one generation per batch (see _Pipeline._generations)
                warn_independent_sampling=False,
            )  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # constraints_func is marked experimental
        return optuna.samplers.TPESampler(
            seed=seed,
            n_startup_trials=spec.startup,
            multivariate=True,
            constant_liar=True,
            constraints_func=_constraints_of if spec.constraints.names() else None,
        )


@dataclass
class Candidate:
    number: int
    params: dict[str, Any] | None  # None: the base scenario as it is (Table 3's gains for the paper)


def case_runs(spec: TuneSpec, cands: list[Candidate], first_run: int = 0) -> list[tuple[int, Any]]:
    """(run id, scenario) for every case of every candidate, candidate by candidate."""
    n = len(spec.cases)
    out = []
    for k, c in enumerate(cands):
        for j, case in enumerate(spec.cases):
            sc = case.scenario if c.params is None else spec.candidate(c.params, case.scenario)
            out.append((first_run + k * n + j, sc))
    return out


def _units(runs: list, workers: int) -> list[list]:
    size = max(1, min(32, math.ceil(len(runs) / (4 * max(workers, 1)))))
    return [runs[i : i + size] for i in range(0, len(runs), size)]


def evaluate(
    spec: TuneSpec, cands: list[Candidate], workers: int, scheduler: str | None, mujoco: bool = False
) -> Iterator[tuple[Candidate, Verdict]]:
    """Each candidate's verdict as soon as all its cases have run (in whatever order they finish);
    mujoco: on the MuJoCo plant (one case per unit: a run takes seconds)."""
    from wmrsab.sweep.run import stream_rows
    from wmrsab.tune.margins import batch_function

    runs = case_runs(spec, cands)
    got: dict[int, dict[int, dict]] = {}
    units = [[r] for r in runs] if mujoco else _units(runs, workers if scheduler is None else 8)
    for rows in stream_rows(units, workers, scheduler, batch_function(spec, mujoco)):
        for k, verdict in judged(spec, rows, got):
            yield cands[k], verdict


def judged(spec: TuneSpec, rows: list[dict], got: dict[int, dict[int, dict]]) -> Iterator[tuple[int, Verdict]]:
    """Add case rows (run id = candidate * cases + case) to got; yield each candidate they complete."""
    n = len(spec.cases)
    for row in rows:
        k, j = divmod(row["run"], n)
        cases = got.setdefault(k, {})
        cases[j] = row
        if len(cases) == n:
            yield k, judge(spec, [cases[i] for i in range(n)])
            del got[k]


VERDICT = "verdict"  # the user attribute of a told trial: status, violations, objectives, case rows


def verdict_of(trial) -> dict[str, Any]:
    return trial.user_attrs.get(VERDICT, {})


PENALTY = 100.0  # CMA-ES's told value: the objective + PENALTY x the violations relative to their limits


def penalised(spec: TuneSpec, v: Verdict) -> float:
    """The exact penalty of one objective: it plus PENALTY times the summed relative violations
    (zero where feasible, so the feasible optimum is the same)."""
    told = v.sampler_violations or v.violations
    excess = sum(max(0.0, x) / violation_scale(spec, k) for k, x in told.items())
    return v.told[0] + PENALTY * min(excess, 1e6)


def told_values(spec: TuneSpec, kind: str, v: Verdict) -> tuple[float, ...]:
    """What the sampler is told. TPE and random search take the constraints apart (constraints_func);
    CMA-ES has none, so it is told the penalised objective."""
    if kind == RANDOM or spec.sampler != "cmaes":
        return v.told
    return (penalised(spec, v),)


def _tell(study, storage, number: int, v: Verdict, told: tuple[float, ...]) -> None:
    study_id = storage.get_study_id_from_name(study.study_name)
    trial_id = storage.get_trial_id_from_study_id_trial_number(study_id, number)
    record = {
        "status": v.status,
        "violations": v.violations,
        "sampler_violations": v.sampler_violations or v.violations,
        "objectives": [None if math.isnan(x) else x for x in v.objectives],
        "cases": v.cases,
    }
    with journal_write():
        storage.set_trial_user_attr(trial_id, VERDICT, record)  # one journal line per trial, then the tell
        study.tell(number, list(told))


def open_study(storage, spec: TuneSpec, kind: str):
    """The study, with our sampler from the start: a tell runs the sampler's after_trial, which
    records the constraint values (a resumed tune that told its orphans through Optuna's default
    sampler lost them and then asked other trials; found by the Ctrl-C resume test)."""
    optuna = _optuna()
    return optuna.create_study(
        storage=storage,
        study_name=kind,
        directions=["minimize"] * len(spec.minimize),
        sampler=sampler(spec, kind, 0),
        load_if_exists=True,
    )


class _Pipeline:
    """Batches of spec.batch trials by number (batch b = trials b*B .. (b+1)*B - 1). Batch b+1 is
    asked and queued while batch b runs, and only then is b told: every ask sees the same study
    (batches < b told, b running), however long the runs take, so the trials do not depend on
    timing, and a resumed tune (which rebuilds that state from the journal) asks what an
    uninterrupted one asks. Each trial's sampler is seeded from the spec's seed and its number."""

    def __init__(self, storage, spec: TuneSpec, kind: str, target: int, runner, tick) -> None:
        self.storage, self.spec, self.kind, self.target = storage, spec, kind, target
        self.study = open_study(storage, spec, kind)
        self.dists = distributions(spec)
        self.runner, self.tick = runner, tick
        self.submitted: set[int] = set()
        self.rows: dict[int, dict[int, dict]] = {}
        self.ready: dict[int, Verdict] = {}  # judged, not yet told (a later batch's)

    def batch_of(self, number: int) -> int:
        return number // self.spec.batch

    def _generations(self) -> bool:
        """CMA-ES: a batch is a generation, asked only once the one before is told (asked early, it
        would be drawn from the generation before and half of every batch wasted)."""
        return self.kind == TUNER and self.spec.sampler == "cmaes"

    def _ask_until(self, end: int) -> None:
        """Create trials up to number end - 1 (the base's values first when the study is new)."""
        from optuna.trial import TrialState

        trials = self.study.get_trials(deepcopy=False)
        if not trials and self.spec.base_in_bounds():
            with journal_write():
                self.study.enqueue_trial(self.spec.base_params())  # the start point (Table 3's gains)
        created = sum(t.state != TrialState.WAITING for t in trials)
        for number in range(created, end):
            self.study.sampler = sampler(self.spec, self.kind, number)
            with journal_write():
                t = self.study.ask(self.dists)
            self._submit(t.number, dict(t.params))

    def _submit(self, number: int, params: dict[str, Any]) -> None:
        if number in self.submitted:
            return
        self.submitted.add(number)
        runs = case_runs(self.spec, [Candidate(number, params)], first_run=number * len(self.spec.cases))
        for i in range(0, len(runs), 32):
            self.runner.submit(runs[i : i + 32])

    def _collect(self, wanted: set[int]) -> None:
        """Run until every trial in wanted is judged; tell those, keep the others' verdicts."""
        while not wanted <= set(self.ready):
            self.ready.update(judged(self.spec, self.runner.next_done(), self.rows))
        for number in sorted(wanted):
            v = self.ready.pop(number)
            _tell(self.study, self.storage, number, v, told_values(self.spec, self.kind, v))

    def run(self) -> None:
        from optuna.trial import TrialState

        B = self.spec.batch
        while True:
            trials = self.study.get_trials(deepcopy=False)
            finished = [t for t in trials if t.state.is_finished()]
            running = {t.number: dict(t.params) for t in trials if t.state == TrialState.RUNNING}
            self.tick(self.kind, len(finished), self.target, best_value(finished))
            if not running:
                if len(finished) >= self.target:
                    return
                self._ask_until(min((len(trials) // B + 1) * B, self.target))
                continue
            b = self.batch_of(min(running))
            for number, params in sorted(running.items()):  # asked before a kill or a dead worker: again
                if self.batch_of(number) <= b + 1:
                    self._submit(number, params)
            # batch b + 1 while b runs; CMA-ES: the rest of b, cut short by a kill (asked after a
            # tell of b's first trial, the rest would see a study the uninterrupted tune never had)
            ahead = 1 if self._generations() else 2
            self._ask_until(min((b + ahead) * B, self.target))
            self._collect({n for n in running if self.batch_of(n) == b})


def run_study(
    storage,
    spec: TuneSpec,
    kind: str,
    trials: int,
    *,
    workers: int,
    scheduler: str | None,
    progress: Progress | None = None,
) -> Any:
    """Bring study `kind` to `trials` finished trials (resuming); returns the Optuna study."""
    from wmrsab.sweep.workers import Runner
    from wmrsab.tune.margins import batch_function

    with Runner(batch_function(spec), workers, scheduler) as runner:
        pipe = _Pipeline(storage, spec, kind, trials, runner, progress or (lambda *a: None))
        pipe.run()
    return pipe.study


def best_value(trials: list) -> float:
    """The best feasible first objective among finished trials (NaN when none is feasible)."""
    vals = [verdict_of(t)["objectives"][0] for t in trials if verdict_of(t).get("status") == "ok"]
    return min(vals) if vals else math.nan
