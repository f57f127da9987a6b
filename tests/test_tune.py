"""wmrsab tune: improvement within a constraint, resume after a kill, seeds, the refined re-run,
bad input."""

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import wmrsab
from wmrsab.errors import ScenarioError
from wmrsab.tune import from_dict, load_spec, run, tune
from wmrsab.tune.study import Candidate
from wmrsab.tune.verify import check

ROOT = Path(__file__).resolve().parents[1]
TWO_STARTS = [[-2.0, 5.0, 5.497787143782138], [1.0, -1.0, 1.5707963267948966]]


def small(trials=20, peak=None, **extra):
    """T = 20 s, two starts, three gains: about 2 s of runs per 20 trials on 2 cores."""
    spec = {
        "base": {"simulation": {"T": 20.0, "saturation": True}},
        "cases": {"starts": TWO_STARTS},
        "search": {
            "gains.k3": {"low": 1.0, "high": 200.0, "log": True},
            "gains.kb": {"low": 0.5, "high": 50.0, "log": True},
            "gains.kc": {"low": 0.5, "high": 50.0, "log": True},
        },
        "objective": {"minimize": ["e1"]},
        "constraints": {"peak_abs_U": peak if peak is not None else "U_max"},
        "tune": {"trials": trials, "batch": 8, "baseline": False, "mujoco": False},
    }
    for table, values in extra.items():
        spec.setdefault(table, {}).update(values)
    return spec


def _write(tmp_path: Path, spec: dict, name="spec.toml") -> Path:
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{json.dumps(k)} = {value(x)}" for k, x in v.items()) + " }"
        return repr(v)

    lines = []
    for table, body in spec.items():
        flat = {k: v for k, v in body.items() if not isinstance(v, dict) or table == "search"}
        nested = {k: v for k, v in body.items() if isinstance(v, dict) and table != "search"}
        if table == "search":
            for field, bounds in body.items():
                lines += [f'[search."{field}"]', *(f"{k} = {value(v)}" for k, v in bounds.items())]
            continue
        lines.append(f"[{table}]")
        lines += [f"{k} = {value(v)}" for k, v in flat.items()]
        for k, v in nested.items():
            lines += [f"[{table}.{k}]", *(f"{kk} = {value(vv)}" for kk, vv in v.items())]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize(("sampler", "trials", "gain"), [("tpe", 20, 0.8), ("cmaes", 32, 0.8)])
@pytest.mark.smoke
def test_a_small_tune_improves_on_its_start_point(tmp_path, sampler, trials, gain):
    """With a limit the start point meets (150 V), the best candidate has a lower objective (the
    rate index e4 (80)) than the start (Table 3's gains, trial 0) and meets the limit on every
    case, refined too. (On e1 over 20 s Table 3's aggressive gains are hard to beat in 20 trials.)
    CMA-ES (a generation per batch of 8) needs four generations for what TPE finds in 20 trials."""
    spec = small(trials=trials, peak=150.0, objective={"minimize": ["e4"]}, tune={"sampler": sampler})
    out = run(from_dict(spec, "t"), tmp_path / "t", workers=2)
    t = out.frame[out.frame["study"] == "tuner"].set_index("trial")
    start = t.loc[0]
    assert (start["gains.k3"], start["gains.kb"], start["gains.kc"]) == (70.0, 7.0, 7.0)
    assert start["status"] == "ok"
    assert out.best.objectives[0] < gain * start["mean_e4"]
    assert all(c["peak_abs_U"] <= 150.0 for c in out.best.refined.cases)
    assert out.best.passed


def test_a_tune_within_U_max_respects_it_where_the_start_does_not(tmp_path):
    out = run(from_dict(small(trials=24), "t"), tmp_path / "t", workers=2)
    t = out.frame[out.frame["study"] == "tuner"].set_index("trial")
    assert t.loc[0, "status"] == "infeasible" and t.loc[0, "violation_peak_abs_U"] > 0  # Table 3: 91.9 V
    ok = t[t["status"] == "ok"]
    assert len(ok) and (ok["violation_peak_abs_U"] <= 0).all()
    assert all(c["peak_abs_U"] <= 40.0 and c["status"] == "ok" for c in out.best.refined.cases)
    files = {p.name for p in (tmp_path / "t").iterdir()}
    assert {"best.toml", "trials.parquet", "tune.md", "history.png", "cases_paths.png", "cases_voltages.png"} <= files
    # best.toml runs as a scenario, with the tuned gains
    from wmrsab.scenario import load

    sc = load(tmp_path / "t" / "best.toml")
    assert sc.gains.k3[0] == pytest.approx(out.best.params["gains.k3"])
    assert sc.simulation.saturation and sc.simulation.T == 20.0


def test_the_same_seed_gives_the_same_trials_and_another_seed_others(tmp_path):
    def params(seed, name):
        spec = from_dict(small(trials=16, peak=150.0, tune={"seed": seed}), "t")
        f = tune(spec, tmp_path / name, workers=2)
        return f.sort_values("trial")[["gains.k3", "gains.kb", "gains.kc", "mean_e1"]].reset_index(drop=True)

    a, b, c = params(3, "a"), params(3, "b"), params(4, "c")
    pd.testing.assert_frame_equal(a, b)
    assert not a.iloc[1:].equals(c.iloc[1:])  # trial 0 is the start point in both


def _cli(spec: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "wmrsab.cli", "tune", str(spec), "--out", str(out), "--workers", "2", *extra]


def _told(journal: Path) -> int:
    """Trials told so far (state changes to COMPLETE in Optuna's journal)."""
    if not journal.exists():
        return 0
    n = 0
    for line in journal.read_text().splitlines():
        try:
            op = json.loads(line)
        except ValueError:
            continue
        n += op.get("op_code") == 6 and op.get("state") == 1  # SET_TRIAL_STATE_VALUES, COMPLETE
    return n


@pytest.mark.parametrize(
    ("how", "sampler"), [(signal.SIGKILL, "tpe"), (signal.SIGINT, "tpe"), (signal.SIGKILL, "cmaes")]
)
@pytest.mark.slow(reason="kills a tune and resumes it")
def test_an_interrupted_tune_resumes_without_losing_or_repeating_a_trial(tmp_path, how, sampler):
    """kill -9 (or Ctrl-C) mid-tune, rerun: trials 0..N-1 once each, with the parameters an
    uninterrupted tune of the same seed asks."""
    spec = _write(tmp_path, small(trials=32, peak=150.0, tune={"batch": 4, "sampler": sampler}))
    out = tmp_path / "o"
    proc = subprocess.Popen(
        _cli(spec, out), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        deadline = time.time() + 300
        while _told(out / "journal.log") < 6 and time.time() < deadline:
            time.sleep(0.01)
        if how == signal.SIGINT:
            os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C: the tune and its workers
        else:
            proc.send_signal(how)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == (-9 if how == signal.SIGKILL else 130), err
    if how == signal.SIGINT:
        assert err.strip().splitlines()[-1] == "wmrsab: interrupted", err
        saved = pd.read_parquet(out / "trials.parquet")
        assert 6 <= len(saved) < 32 and saved["trial"].is_unique
    again = subprocess.run(_cli(spec, out), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    resumed = pd.read_parquet(out / "trials.parquet")
    assert sorted(resumed["trial"]) == list(range(32))
    # every told trial carries its constraint values for the sampler, the re-run orphans too
    from wmrsab.tune.study import Folder, open_study

    folder = Folder(out, load_spec(spec))
    try:
        told = open_study(folder.storage(), load_spec(spec), "tuner").get_trials(deepcopy=False)
    finally:
        folder.close()
    if sampler == "tpe":  # its constraint values survive the resume (CMA-ES is told a penalty instead)
        assert all("constraints" in t.system_attrs for t in told)
    whole = tune(load_spec(spec), tmp_path / "whole", workers=2)
    cols = ["trial", "gains.k3", "gains.kb", "gains.kc", "mean_e1"]
    pd.testing.assert_frame_equal(
        resumed[cols].sort_values("trial").reset_index(drop=True),
        whole[cols].sort_values("trial").reset_index(drop=True),
    )


def test_a_kill_inside_an_ask_resumes_with_the_parameters_an_uninterrupted_tune_asks(tmp_path):
    """Optuna writes a new trial and its parameters as separate journal lines: a kill -9 between
    them (seen in CI) left a trial with one parameter and the resume failed with KeyError. Here the
    journal of a finished tune is cut right after the first parameter of trial 12."""
    spec = load_spec(_write(tmp_path, small(trials=16, peak=150.0, tune={"batch": 4})))

    def after_trial_12s_first_parameter(ops):
        creates = [i for i, op in enumerate(ops) if op["op_code"] == 4]
        return next(i for i in range(creates[12], len(ops)) if ops[i]["op_code"] == 5)

    _assert_a_cut_journal_resumes_as_the_whole(tmp_path, spec, after_trial_12s_first_parameter)


def _assert_a_cut_journal_resumes_as_the_whole(tmp_path, spec, cut_at) -> None:
    """Tune spec whole, cut its journal after line cut_at(journal ops), resume: the same trials."""
    whole = tune(spec, tmp_path / "whole", workers=2)
    lines = (tmp_path / "whole" / "journal.log").read_bytes().splitlines(keepends=True)
    cut = cut_at([json.loads(line) for line in lines])
    out = tmp_path / "cut"
    out.mkdir()
    (out / "journal.log").write_bytes(b"".join(lines[: cut + 1]))
    (out / "tune.json").write_bytes((tmp_path / "whole" / "tune.json").read_bytes())
    resumed = tune(spec, out, workers=2)
    cols = ["trial", "gains.k3", "gains.kb", "gains.kc", "mean_e1"]
    pd.testing.assert_frame_equal(
        resumed[cols].sort_values("trial").reset_index(drop=True),
        whole[cols].sort_values("trial").reset_index(drop=True),
    )


def test_a_kill_between_the_asks_of_a_cma_es_generation_resumes_with_the_same_trials(tmp_path):
    """CMA-ES asks a generation (a batch) at once. A kill -9 after trial 9's ask, before trial 10's
    (seen in CI): the resume told trial 9 and only then asked 10 and 11, from a study the
    uninterrupted tune never had, and every later trial differed."""
    spec = load_spec(_write(tmp_path, small(trials=16, peak=150.0, tune={"batch": 4, "sampler": "cmaes"})))

    def after_trial_9s_last_parameter(ops):
        creates = [i for i, op in enumerate(ops) if op["op_code"] == 4]
        return max(i for i in range(creates[9], creates[10]) if ops[i]["op_code"] == 5)

    _assert_a_cut_journal_resumes_as_the_whole(tmp_path, spec, after_trial_9s_last_parameter)


def test_the_refined_rerun_flags_a_candidate_that_exploits_a_coarse_step():
    """A fixed 250 ms step: the sign law of (63) chatters at the step, so e4 (80) is the step's
    (halving it moves e4 by 99 %, measured). The same candidate on the adaptive default passes."""
    coarse = small(peak=300.0, objective={"minimize": ["e4"]})
    coarse["base"]["simulation"].update(
        integrator="fixed", h=0.25, h_start=0.25, sample=0.25, refine_on_divergence=False
    )
    params = {"gains.k3": 70.0, "gains.kb": 7.0, "gains.kc": 7.0}
    for spec_dict, should_pass in ((coarse, False), (small(peak=300.0, objective={"minimize": ["e4"]}), True)):
        spec = from_dict(spec_dict, "t")
        from wmrsab.tune.study import evaluate

        _, verdict = next(iter(evaluate(spec, [Candidate(0, params)], 2, None)))
        (c,) = check(spec, [(Candidate(0, params), verdict.objectives)], 2, None)
        assert c.passed is should_pass, (c.change, c.reason)
        if not should_pass:
            assert "objective moved" in c.reason


def test_the_refined_rerun_clips_at_u_max_also_for_a_base_without_saturation():
    """The refined re-run judges with U clipped at U_max whatever the base sets (issue 34: dropping
    that for a base without saturation let a candidate whose demand the drive cannot give pass)."""
    from wmrsab.tune.study import evaluate
    from wmrsab.tune.verify import refined_spec

    unclipped = small()
    unclipped["base"]["simulation"]["saturation"] = False
    unclipped["cases"] = {"starts": [[4.0, -3.0, 1.5707963267948966]]}  # Table 3 asks 260 V there
    del unclipped["constraints"]  # no voltage constraint: only the re-run can tell
    spec = from_dict(unclipped, "t")
    assert not any(c.scenario.simulation.saturation for c in spec.cases)
    assert all(c.scenario.simulation.saturation for c in refined_spec(spec).cases)
    params = {"gains.k3": 70.0, "gains.kb": 7.0, "gains.kc": 7.0}  # Table 3's
    _, verdict = next(iter(evaluate(spec, [Candidate(0, params)], 2, None)))
    (c,) = check(spec, [(Candidate(0, params), verdict.objectives)], 2, None)
    assert not c.passed and ("objective moved" in c.reason or "diverged" in c.reason), (c.change, c.reason)


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"search": {"gains.k9": {"low": 1.0, "high": 2.0}}}, "gains.k9"),
        ({"search": {"gains.k3": {"low": 0.0, "high": 2.0}}}, "gains.k3"),
        ({"search": {"gains.m1": {"low": 0, "high": 5}}}, "gains.m1"),
        ({"search": {"gains.k3": {"low": 2.0, "high": 1.0}}}, "low < high"),
        ({"cases": {"starts": []}}, "starts"),
        ({"objective": {"minimize": ["e9"]}}, "e9"),
        ({"objective": {"minimize": ["e1", "e2", "e3"]}}, "one or two"),
        ({"constraints": {"peak_volts": 40.0}}, "peak_volts"),
        ({"constraints": {"settled_by": 500.0}}, "settled_by"),
        ({"tune": {"sampler": "grid"}}, "sampler"),
        ({"cases": {"uncertainty": {"samples": 2, "fields": {"gains.k3": {"percent": 5}}}}}, "gains.k3"),
    ],
)
def test_bad_specs_name_the_field(change, needle):
    spec = small()
    for table, values in change.items():
        spec[table] = {**spec.get(table, {}), **values} if table != "search" else {**spec["search"], **values}
    with pytest.raises(ScenarioError) as err:
        from_dict(spec, "t.toml")
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_a_bound_outside_the_derivation_s_assumption_says_so():
    spec = small()
    spec["search"]["gains.ka"] = {"low": -1.0, "high": 1.0}
    with pytest.raises(ScenarioError, match=r"gains.ka.*derive/ assumes"):
        from_dict(spec, "t.toml")


def test_bad_input_on_the_command_line_is_one_line_and_exit_2(tmp_path):
    spec = small()
    spec["objective"]["minimize"] = ["nothing"]
    proc = subprocess.run(_cli(_write(tmp_path, spec), tmp_path / "o"), cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "nothing" in lines[0], proc.stderr


def test_no_feasible_trial_is_one_line_naming_the_least_violating_trial(tmp_path):
    spec = _write(tmp_path, small(trials=8, peak=1.0))
    proc = subprocess.run(_cli(spec, tmp_path / "o"), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 6, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert "no feasible trial in 8" in line and "least violating: trial" in line and "peak_abs_U" in line
    assert len(pd.read_parquet(tmp_path / "o" / "trials.parquet")) == 8
    assert (tmp_path / "o" / "tune.md").exists() and not (tmp_path / "o" / "best.toml").exists()
    # piped, it says each batch as it ends (it printed nothing until the tune ended): 8 trials in
    # batches of 8, so one line per study
    said = [ln for ln in proc.stderr.splitlines() if " trials, best feasible " in ln]
    assert said == ["tuner: 8/8 trials, best feasible -"], proc.stderr


def test_two_tunes_on_one_folder_and_another_spec_are_refused(tmp_path):
    from wmrsab.errors import WmrsabError
    from wmrsab.tune.study import Folder

    spec = from_dict(small(), "t")
    held = Folder(tmp_path / "o", spec)
    try:
        with pytest.raises(WmrsabError, match="another tune") as err:
            Folder(tmp_path / "o", spec)
        assert err.value.exit_code == 1
    finally:
        held.close()
    other = from_dict(small(tune={"seed": 9}), "u")
    with pytest.raises(ScenarioError, match="different spec"):
        Folder(tmp_path / "o", other)


def test_the_example_specs_load():
    for path in sorted((ROOT / "examples").glob("tune-*.toml")):
        spec = load_spec(path)
        assert spec.cases and spec.search


def test_cvar_is_the_mean_of_the_worst_share():
    import numpy as np

    from wmrsab.tune.judge import aggregate

    v = np.array([1.0, 2.0, 3.0, 10.0])
    assert aggregate(v, "cvar", 0.75) == 10.0
    assert aggregate(v, "cvar", 0.5) == 6.5
    assert aggregate(v, "max", 0) == 10.0 and aggregate(v, "mean", 0) == 4.0


def test_a_tune_runs_on_a_dask_scheduler(tmp_path):
    distributed = pytest.importorskip("distributed")
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = str(ROOT)
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        frame = tune(from_dict(small(trials=8, peak=150.0), "t"), tmp_path / "d", scheduler=cluster.scheduler_address)
    finally:
        cluster.close()
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old
    assert sorted(frame["trial"]) == list(range(8))


def test_the_report_s_tune_is_the_example_spec():
    """examples/tune-actuator-limit.toml and the report's built-in spec are one spec."""
    from wmrsab.report.tuning import spec

    assert load_spec(ROOT / "examples" / "tune-actuator-limit.toml").digest == spec().digest


def test_the_report_sets_table_3_beside_the_tuned_gains_whatever_the_tune_starts_from():
    """The spec starts CMA-ES elsewhere (Table 3 diverges under the current limit); its comparison
    rows still run Table 3's own values."""
    from wmrsab.report.tuning import spec, table3

    sp = spec()
    assert sp.base.simulation.current_limit and sp.base.gains.gamma[0] != 500.0
    assert table3(sp) == {
        "gains.k1": 0.4, "gains.k2": 0.4, "gains.k3": 70.0, "gains.gamma": 500.0, "gains.rho": 0.01,
        "gains.ka": 0.1, "gains.kb": 7.0, "gains.kc": 7.0,
    }  # fmt: skip


@pytest.mark.slow(reason="waits for a killed worker to be noticed")
def test_a_dead_worker_is_one_line_and_exit_5_and_the_rerun_retries_its_trials(tmp_path):
    psutil = pytest.importorskip("psutil")
    spec = _write(tmp_path, small(trials=48, peak=150.0, tune={"batch": 4}))
    out = tmp_path / "o"
    proc = subprocess.Popen(_cli(spec, out), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 300
        while _told(out / "journal.log") < 4 and time.time() < deadline:
            time.sleep(0.01)
        parent = psutil.Process(proc.pid)
        workers = []
        while not workers and time.time() < deadline:  # a batch's pool is up most of the time
            workers = [c for c in parent.children() if c.cmdline() == parent.cmdline()]
        workers[0].kill()
        _, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 5, err
    lines = err.strip().splitlines()
    assert "worker process died" in lines[-1] and "rerun" in lines[-1], err
    again = subprocess.run(_cli(spec, out), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert sorted(pd.read_parquet(out / "trials.parquet")["trial"]) == list(range(48))


def test_an_orphan_told_after_reopening_keeps_its_constraint_values(tmp_path):
    """What a resume does before it asks anything: tell a trial asked by an earlier process."""
    from wmrsab.tune.judge import Verdict
    from wmrsab.tune.study import Folder, _tell, distributions, open_study

    spec = from_dict(small(tune={"sampler": "tpe"}), "t")
    folder = Folder(tmp_path / "o", spec)
    try:
        storage = folder.storage()
        number = open_study(storage, spec, "tuner").ask(distributions(spec)).number
        again = open_study(storage, spec, "tuner")  # as a new process would
        v = Verdict((1.0,), {"peak_abs_U": 3.0}, "infeasible", [])
        _tell(again, storage, number, v, v.told)
        (t,) = again.get_trials(deepcopy=False)
        assert t.system_attrs["constraints"] == [3.0]
    finally:
        folder.close()


def _row(**over):
    row = {"e1": 1.0, "e2": 0.0, "e3": 0.0, "e4": 0.0, "peak_abs_U": 30.0, "peak_mu_required": 0.5,
           "time_above_mu": 0.0, "settling_time": 10.0, "control_energy": 1.0, "status": "ok"}  # fmt: skip
    return {**row, **over}


def test_the_traction_and_margin_constraints_are_judged_per_case():
    """peak_abs_U against U_max less the margin, mu_required against each case's ground.mu, and
    time_above_mu: the largest excess over the cases; a MuJoCo row has no traction to judge."""
    from wmrsab.tune.judge import judge

    spec = from_dict(
        small(constraints={"peak_abs_U": "U_max", "margin": 2.0, "mu_required": "mu", "time_above_mu": 0.2}), "t"
    )
    v = judge(spec, [_row(peak_abs_U=39.0, peak_mu_required=1.3), _row(time_above_mu=0.5)])
    assert v.violations["peak_abs_U"] == pytest.approx(1.0)  # 39 V against 40 - 2
    assert v.violations["mu_required"] == pytest.approx(0.3)
    assert v.violations["time_above_mu"] == pytest.approx(0.3)
    assert v.status == "infeasible"
    mujoco = judge(spec, [_row(peak_mu_required=math.nan, time_above_mu=math.nan, plant="mujoco")] * 2)
    assert mujoco.violations["mu_required"] == 0.0 and mujoco.violations["time_above_mu"] == 0.0
    missing = judge(spec, [_row(peak_mu_required=math.nan)] * 2)  # an analytic row without it
    assert missing.violations["mu_required"] > 1e8


def test_cma_es_is_told_an_exact_penalty():
    """Feasible: the objective itself; infeasible: plus 100 x the violation relative to its limit."""
    from wmrsab.tune.judge import judge
    from wmrsab.tune.study import PENALTY, TUNER, told_values

    spec = from_dict(small(constraints={"peak_abs_U": "U_max", "mu_required": "mu"}), "t")
    ok = judge(spec, [_row(), _row()])
    assert told_values(spec, TUNER, ok) == ok.objectives
    bad = judge(spec, [_row(peak_abs_U=44.0), _row(peak_mu_required=1.5)])
    assert told_values(spec, TUNER, bad)[0] == pytest.approx(1.0 + PENALTY * (4.0 / 40.0 + 0.5 / 1.0))
    tpe = from_dict(small(tune={"sampler": "tpe"}), "t")
    assert told_values(tpe, TUNER, bad) == bad.told  # TPE takes the constraints apart


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"constraints": {"mu_required": "grip"}}, "mu_required"),
        ({"constraints": {"mu_required": -1.0}}, "mu_required"),
        ({"constraints": {"peak_abs_U": 40.0, "margin": 50.0}}, "margin"),
        ({"constraints": {"time_above_mu": 500.0}}, "time_above_mu"),
        ({"tune": {"sampler": "cmaes"}, "objective": {"minimize": ["e1", "e4"]}}, "cmaes"),
        ({"tune": {"polish": -3}}, "polish"),
    ],
)
def test_bad_traction_and_sampler_keys_name_the_field(change, needle):
    with pytest.raises(ScenarioError, match=needle):
        from_dict(small(**change), "t")


def test_the_verification_refuses_a_candidate_that_fails_on_the_mujoco_plant(monkeypatch):
    """check(): a candidate that passes the refined re-run but diverges on MuJoCo (or moves the
    objective by more than 10 % there) is not passed; one past the MuJoCo budget is owed, not passed."""
    from wmrsab.tune import verify
    from wmrsab.tune.judge import Verdict
    from wmrsab.tune.study import Candidate

    spec = from_dict(small(tune={"mujoco": True}), "t")
    good = Verdict((1.0,), {"peak_abs_U": -1.0}, "ok", [])

    def fake(spec, cands, workers, scheduler, mujoco=False):
        for c in cands:
            if not mujoco:
                yield c, good
            elif c.number == 1:
                yield c, Verdict((float("nan"),), {"peak_abs_U": 1e9}, "diverged", [])
            elif c.number == 2:
                yield c, Verdict((1.2,), {"peak_abs_U": -1.0}, "ok", [])
            else:
                yield c, Verdict((1.05,), {"peak_abs_U": -1.0}, "ok", [])

    monkeypatch.setattr(verify, "evaluate", fake)
    monkeypatch.setattr(verify, "mujoco_available", lambda: True)
    cands = [(Candidate(n, {"gains.k3": 50.0}), (1.0,)) for n in (1, 2, 3, 4)]
    c1, c2, c3, c4 = verify.check(spec, cands, 1, None, mujoco_limit=3)
    assert not c1.passed and "MuJoCo plant diverged" in c1.reason
    assert not c2.passed and "off on the MuJoCo plant" in c2.reason  # 20 % off
    assert c3.passed and c3.mujoco_change == (pytest.approx(0.05),)
    assert not c4.passed and c4.mujoco_owed and "not run on the MuJoCo plant" in c4.reason


def test_the_verification_refuses_a_candidate_that_fails_under_the_sampled_controller(monkeypatch):
    """check() with [tune] period: a candidate that passes the refined re-run but diverges with the
    controller sampled (or moves the objective by more than 5 % there) is not passed, and is not
    run on the MuJoCo plant; the sampled cases are the spec's at that period."""
    from wmrsab.tune import verify
    from wmrsab.tune.judge import Verdict
    from wmrsab.tune.study import Candidate

    spec = from_dict(small(tune={"mujoco": True, "period": 0.01}), "t")
    good = Verdict((1.0,), {"peak_abs_U": -1.0}, "ok", [])
    seen = {}

    def fake(spec, cands, workers, scheduler, mujoco=False):
        sampled = spec.cases[0].scenario.controller.period > 0
        seen.setdefault("periods", set()).update(c.scenario.controller.period for c in spec.cases)
        for c in cands:
            seen.setdefault("mujoco", []).extend([c.number] if mujoco else [])
            if sampled and c.number == 1:
                yield c, Verdict((float("nan"),), {"peak_abs_U": 1e9}, "diverged", [])
            elif sampled and c.number == 2:
                yield c, Verdict((1.08,), {"peak_abs_U": -1.0}, "ok", [])
            elif sampled:
                yield c, Verdict((1.02,), {"peak_abs_U": -1.0}, "ok", [])
            else:
                yield c, good

    monkeypatch.setattr(verify, "evaluate", fake)
    monkeypatch.setattr(verify, "mujoco_available", lambda: True)
    cands = [(Candidate(n, {"gains.k3": 50.0}), (1.0,)) for n in (1, 2, 3)]
    c1, c2, c3 = verify.check(spec, cands, 1, None)
    assert not c1.passed and "sampled controller diverged" in c1.reason
    assert not c2.passed and "off under the sampled controller" in c2.reason  # 8 % off
    assert c3.passed and c3.sampled_change == (pytest.approx(0.02),)
    assert seen["mujoco"] == [3] and seen["periods"] == {0.0, 0.01}


@pytest.mark.parametrize(
    "period, message",
    [(-1.0, "control period in s"), ("fast", "control period in s"), (1000.0, "must be <= simulation.T")],
)
def test_a_verification_period_the_cases_cannot_run_is_one_line(period, message):
    with pytest.raises(ScenarioError, match=r"\[tune\] period") as exc:
        from_dict(small(tune={"period": period}), "t")
    assert message in str(exc.value)


def test_a_tune_with_a_period_writes_the_sampled_rows(tmp_path):
    spec = small(trials=8, peak=300.0, tune={"period": 0.01})
    out = tmp_path / "o"
    run(from_dict(spec, "t"), out)
    text = (out / "tune.md").read_text()
    assert "## With the sampled controller" in text and "| tuned, sampled at 10 ms |" in text
    assert "| sampled mean e1 (77), m² |" in text  # the verification table's column, with its unit


def test_cma_es_polishes_a_quarter_of_its_trials_by_default_and_nothing_else_does():
    """The default that wins at equal budget (docs/benchmark.md: 240 trials + 60 evaluations)."""
    assert from_dict(small(trials=240), "t").polish == 60
    assert from_dict(small(trials=240, tune={"sampler": "tpe"}), "t").polish == 0
    assert from_dict(small(trials=240, tune={"polish": 7}), "t").polish == 7
    two = small(trials=240, objective={"minimize": ["e1", "peak_abs_U"]})
    assert from_dict(two, "t").polish == 0


def _chance_spec(share, samples=4):
    return from_dict(
        small(
            cases={
                "starts": TWO_STARTS,
                "uncertainty": {
                    "samples": samples,
                    "seed": 1,
                    "nominal": True,
                    "fields": {"motor.K_m": {"percent": 20}},
                },
            },
            constraints={"peak_abs_U": "U_max", "mu_required": "mu", "on_draws": share},
        ),
        "t",
    )


def test_the_chance_form_drops_the_worst_draws_and_never_the_base_plant():
    """on_draws = 0.75 of 4 draws: the base plant's two starts and three draws' must meet the
    constraints; the draw that breaks them worst is left out, objective included."""
    from wmrsab.tune.judge import judge

    spec = _chance_spec(0.75)
    assert [c.draw for c in spec.cases] == [None, 0, 1, 2, 3] * 2  # starts x (nominal, draws)
    rows = [_row() for _ in spec.cases]
    for i, c in enumerate(spec.cases):
        if c.draw == 2:
            rows[i] = _row(peak_abs_U=90.0, e1=50.0)  # far out on both starts
        if c.draw == 0 and i < 5:
            rows[i] = _row(peak_abs_U=41.0)  # a little out on one start
    v = judge(spec, rows)
    assert v.dropped == (2,) and v.status == "infeasible"
    assert v.violations["peak_abs_U"] == pytest.approx(1.0)  # draw 0's, not draw 2's 50 V
    assert v.objectives[0] == pytest.approx(1.0)  # draw 2's e1 left out
    assert spec.digest != _chance_spec(1.0).digest  # a resume under another share is refused
    worst_case = judge(_chance_spec(1.0), rows)
    assert worst_case.dropped == () and worst_case.violations["peak_abs_U"] == pytest.approx(50.0)
    assert worst_case.objectives[0] > 1.0
    rows = [_row(peak_mu_required=1.2) if c.draw is None else r for r, c in zip(rows, spec.cases)]
    assert judge(_chance_spec(0.25), rows).violations["mu_required"] == pytest.approx(0.2)  # the base: always


def test_a_draw_that_diverges_can_be_the_one_left_out():
    from wmrsab.tune.judge import judge

    spec = _chance_spec(0.75)
    rows = [_row(status="diverged", peak_abs_U=math.nan) if c.draw == 3 else _row() for c in spec.cases]
    assert judge(spec, rows).status == "ok" and judge(_chance_spec(1.0), rows).status == "diverged"


@pytest.mark.parametrize(
    ("constraints", "uncertainty", "needle"),
    [
        ({"on_draws": 0.0}, True, "on_draws: a share in (0, 1]"),
        ({"on_draws": 1.5}, True, "on_draws: a share in (0, 1]"),
        ({"on_draws": 0.5}, False, "on_draws: a share of the plant draws; add [cases.uncertainty]"),
    ],
)
def test_bad_chance_forms_name_the_field(constraints, uncertainty, needle):
    cases = {"starts": TWO_STARTS}
    if uncertainty:
        cases["uncertainty"] = {"samples": 2, "fields": {"motor.K_m": {"percent": 20}}}
    with pytest.raises(ScenarioError, match=re.escape(needle)):
        from_dict(small(cases=cases, constraints={"peak_abs_U": "U_max", **constraints}), "t")
    bad = {"samples": 2, "nominal": "yes", "fields": {"motor.K_m": {"percent": 20}}}
    with pytest.raises(ScenarioError, match=r"uncertainty\]\.nominal: true"):
        from_dict(small(cases={"uncertainty": bad}), "t")


def test_tune_md_s_constraint_columns_carry_units_and_say_diverged():
    """They printed -0.794 and -31.5 with no unit, and a diverged candidate's 1e9 placeholder."""
    from wmrsab.tune.judge import judge
    from wmrsab.tune.output import aggregate_table

    spec = from_dict(small(constraints={"peak_abs_U": "U_max", "mu_required": "mu", "settled_by": 15.0}), "t")
    ok = judge(spec, [_row(peak_abs_U=39.0), _row()])
    failed = judge(spec, [_row(status="diverged", peak_abs_U=math.nan, peak_mu_required=math.nan), _row()])
    table = aggregate_table(spec, {"tuned": ok, "other": failed})
    head = table.splitlines()[0]
    assert (
        "peak_abs_U excess (V)" in head and "mu_required excess (mu)" in head and "settled_by excess (s late)" in head
    )
    assert "| tuned | 1 | -1 |" in table  # 39 V against 40 V
    other = next(line for line in table.splitlines() if line.startswith("| other"))
    assert other.count("diverged") >= 3 and "1e+09" not in table


def test_the_history_figure_names_its_sampler_and_its_objective_with_unit(monkeypatch, tmp_path):
    """It said 'tuner (TPE)' under CMA-ES and labelled its axis with a column name (issue 35)."""
    from wmrsab import figures
    from wmrsab.tune import plots as tune_plots

    kept = {}
    monkeypatch.setattr(figures, "save", lambda fig, path: kept.setdefault(path.name, fig) and path)
    frame = pd.DataFrame(
        {"study": ["tuner"] * 3 + ["random"] * 3, "trial": [0, 1, 2] * 2, "status": ["ok", "infeasible", "ok"] * 2,
         "mean_e1": [2.0, 9.0, 1.5, 3.0, 9.0, 2.5]}
    )  # fmt: skip
    tune_plots.history(frame, "mean_e1", 2.2, "base gains (ok)", tmp_path / "history.png", "cmaes")
    ax = kept["history.png"].axes[0]
    assert ax.get_ylabel() == "best feasible mean e1 (77), m²"
    labels = ax.get_legend_handles_labels()[1]
    assert labels[0] == "tuner (CMA-ES)" and "random search, same budget" in labels
    # plain tick labels on the log axis (it read '2x10^0'), and the trials before the first feasible one
    fig = kept["history.png"]
    fig.canvas.draw()
    texts = [t.get_text() for t in ax.get_yticklabels(minor=True) + ax.get_yticklabels()]
    assert any(texts) and not any("times" in t or "^" in t for t in texts), texts
    assert "tuner: no feasible trial yet" not in labels  # trial 0 is feasible
    frame.loc[0, "status"] = "infeasible"  # the tuner's first feasible trial is now trial 2
    kept.clear()
    tune_plots.history(frame, "mean_e1", 2.2, "base gains (ok)", tmp_path / "history.png", "cmaes")
    ax = kept["history.png"].axes[0]
    (span,) = [p for p in ax.patches if p.get_label() == "tuner: no feasible trial yet"]
    assert span.get_x() == 0.5 and span.get_width() == 2.0  # trials 1 and 2 (numbered from 1 on the axis)


@pytest.mark.parametrize("mujoco", [False, True])
@pytest.mark.parametrize("period", [0.0, 0.01])
@pytest.mark.parametrize("saturation", [True, False])
def test_a_tune_runs_on_every_base_a_user_can_give(tmp_path, saturation, period, mujoco):
    """A base that sets saturation and one that does not, continuous and sampled, verified on the
    MuJoCo plant or not: the cases keep it, the refined re-run clips at U_max either way (as the
    drive does), the MuJoCo verification runs every case, and a best.toml comes out."""
    from wmrsab.tune.verify import mujoco_available, refined_spec

    if mujoco and not mujoco_available():
        pytest.skip("needs the MuJoCo plant")
    spec_dict = small(trials=4, tune={"mujoco": mujoco})
    spec_dict["base"]["simulation"].update(T=2.0, saturation=saturation)
    if period:
        spec_dict["base"]["controller"] = {"period": period}
    spec_dict["constraints"] = {"peak_abs_U": 1e6}
    spec = from_dict(spec_dict, "t")
    assert all(c.scenario.simulation.saturation == saturation for c in spec.cases)
    assert all(c.scenario.controller.period == period for c in spec.cases)
    assert all(c.scenario.simulation.saturation for c in refined_spec(spec).cases)
    outcome = run(spec, tmp_path / "t")
    assert (tmp_path / "t" / "best.toml").is_file() and outcome.best is not None
    verified = outcome.best.mujoco
    assert (verified is not None) == mujoco
    if mujoco:  # every case ran on MuJoCo
        assert len(verified.cases) == len(spec.cases) and all(c["status"] == "ok" for c in verified.cases)


def test_a_polish_that_finds_no_better_point_is_not_verified_again(tmp_path, monkeypatch):
    """The polish returns its start when nothing better is feasible: that start is the best trial,
    verified already, so no second verification runs (it cost the report's tune 30 MuJoCo runs) and
    tune.md says so."""
    from wmrsab.tune import verify

    checked: list[int] = []
    real = verify.check

    def counting(spec, cands, *args, **kwargs):
        checked.extend(c.number for c, _ in cands)
        return real(spec, cands, *args, **kwargs)

    monkeypatch.setattr(verify, "check", counting)
    spec = from_dict(small(trials=12, peak=1e6, tune={"polish": 1}), "t")  # one evaluation: the start itself
    outcome = run(spec, tmp_path / "t")
    assert outcome.best is not None and outcome.best.number >= 0
    assert checked and all(n >= 0 for n in checked), checked  # the polish (-1) never re-verified
    assert "polish found no better feasible point than trial" in (tmp_path / "t" / "tune.md").read_text()


@pytest.mark.parametrize(("sampler", "first_other"), [("cmaes", None), ("random", None), ("tpe", 8)])
def test_an_extended_tune_is_the_straight_tune_for_cma_es_and_random_and_differs_after_the_old_budget_for_tpe(
    tmp_path, sampler, first_other
):
    """As docs/tuning.md says: `--trials 16` over an 8-trial tune asks what a straight 16-trial tune
    asks with CMA-ES (a generation is asked once the one before is told) and random search (each
    trial seeded by its number); TPE's trials differ from the old budget on (a straight tune asks
    each batch while the one before still runs, the extension once it is told)."""
    cols = ["trial", "gains.k3", "gains.kb", "gains.kc"]
    frames = []
    for trials, out in [(8, "ext"), (16, "ext"), (16, "whole")]:
        spec = _write(tmp_path, small(trials=trials, peak=150.0, tune={"batch": 4, "sampler": sampler, "polish": 0}))
        f = tune(load_spec(spec), tmp_path / out, workers=2)
        frames.append(f[f["study"] == "tuner"][cols].sort_values("trial").reset_index(drop=True))
    extended, whole = frames[1], frames[2]
    assert list(extended["trial"]) == list(range(16))
    same = (extended - whole).abs().max(axis=1) == 0
    assert (None if same.all() else int(extended["trial"][~same].iloc[0])) == first_other


def test_the_journal_opens_read_only_with_optunas_own_storage(tmp_path):
    """As docs/tuning.md shows (and as optuna-dashboard opens it): Optuna's JournalStorage loads the
    tuner study with every trial, and reading it leaves the journal byte for byte as it was."""
    import hashlib

    import optuna
    from optuna.storages.journal import JournalFileBackend

    out = tmp_path / "o"
    tune(load_spec(_write(tmp_path, small(trials=8, peak=150.0, tune={"batch": 4}))), out, workers=2)
    journal = out / "journal.log"
    before = hashlib.sha256(journal.read_bytes()).hexdigest()
    storage = optuna.storages.JournalStorage(JournalFileBackend(str(journal)))
    study = optuna.load_study(study_name="tuner", storage=storage)
    assert [t.number for t in study.trials] == list(range(8))
    assert set(study.trials[0].params) == {"gains.k3", "gains.kb", "gains.kc"}
    assert "verdict" in study.trials[0].user_attrs
    assert hashlib.sha256(journal.read_bytes()).hexdigest() == before


def test_settled_by_is_seconds_late_and_a_case_never_settled_is_counted_apart():
    """The settled_by excess is in seconds, over the cases that settle; a case that never settles is
    the `unsettled` count (it was T + 1 s - settled_by, a flag mixed with seconds)."""
    from wmrsab.tune.judge import judge

    spec = from_dict(small(constraints={"settled_by": 15.0}), "t")
    v = judge(spec, [_row(settling_time=17.5), _row(settling_time=12.0)])
    assert v.violations == {
        "peak_abs_U": pytest.approx(-10.0),
        "diverged": 0.0,
        "settled_by": pytest.approx(2.5),
        "unsettled": 0.0,
    }
    v = judge(spec, [_row(settling_time=math.nan), _row(settling_time=12.0)])
    assert v.violations["settled_by"] == pytest.approx(-3.0) and v.violations["unsettled"] == 1.0
    assert v.status == "infeasible"
    v = judge(spec, [_row(settling_time=math.nan), _row(settling_time=math.nan)])
    assert v.violations["settled_by"] == 0.0 and v.violations["unsettled"] == 2.0
    # the sampler is told settled_by as one value, a never-settled case settling at T + 1 s (T = 20 s)
    assert v.sampler_violations == {"peak_abs_U": pytest.approx(-10.0), "diverged": 0.0, "settled_by": 6.0}


def _two_objective_outcome(tmp_path, constraints):
    """A two-objective tune (e1 against peak |U|) on an 80 V drive over a k3 range: its front runs
    from about 62 V (k3 near 12) to 360 V, e1 falling as the voltage rises."""
    from wmrsab.tune.run import NoFeasibleCandidate

    spec = small(trials=16, objective={"minimize": ["e1", "peak_abs_U"], "aggregate": "max"}, tune={"batch": 8})
    spec["constraints"] = constraints
    spec["search"] = {"gains.k3": {"low": 0.5, "high": 400.0, "log": True}}
    spec["base"]["motor"] = {"U_max": 80.0}
    try:
        return run(from_dict(spec, "t"), tmp_path / "o", workers=2), None
    except NoFeasibleCandidate as exc:
        return exc.outcome, exc


def test_a_pareto_best_toml_is_the_lowest_e1_front_point_within_u_max(tmp_path):
    """Without a voltage constraint the front's lowest-e1 end asks for more than the drive's 40 V:
    best.toml is the best verified front point within every case's U_max instead."""
    from wmrsab.tune.verify import within_drive

    outcome, failed = _two_objective_outcome(tmp_path, {"diverged": False})
    assert failed is None
    passed = [c for c in outcome.checks if c.passed]
    assert any(not within_drive(outcome.spec, c.refined.cases) for c in passed)  # the front goes beyond
    assert within_drive(outcome.spec, outcome.best.refined.cases)
    inside = [c for c in passed if within_drive(outcome.spec, c.refined.cases)]
    assert outcome.best.objectives[0] == min(c.objectives[0] for c in inside)
    head = (tmp_path / "o" / "best.toml").read_text().splitlines()[0]
    assert f"trial {outcome.best.number}" in head


def test_a_pareto_front_beyond_u_max_everywhere_is_refused_in_one_line(tmp_path, monkeypatch):
    import importlib

    monkeypatch.setattr(importlib.import_module("wmrsab.tune.run"), "within_drive", lambda spec, cases: False)
    _, failed = _two_objective_outcome(tmp_path, {"diverged": False})
    assert failed is not None and failed.exit_code == 6
    assert str(failed).startswith("no point of the verified Pareto front stays within each case's U_max")
    assert "\n" not in str(failed) and not (tmp_path / "o" / "best.toml").exists()


def test_the_pareto_figure_has_units_and_a_limit_line_only_where_the_spec_has_one(tmp_path, monkeypatch):
    from wmrsab import figures as shared

    figures = {}
    save = shared.save
    monkeypatch.setattr(shared, "save", lambda fig, path: figures.setdefault(path.name, fig) and save(fig, path))
    _two_objective_outcome(tmp_path, {"diverged": False})
    ax = figures["pareto.png"].axes[0]
    assert ax.get_xlabel() == "max peak |U|, V" and ax.get_ylabel() == "max e1 (77), m²"
    labels = [h.get_label() for h in ax.get_legend_handles_labels()[0]]
    assert not any("limit" in lab or "constraint" in lab for lab in labels)
    assert not any("no point" in lab for lab in labels)  # said on the axes, not as an empty legend entry
    figures.clear()
    _two_objective_outcome(tmp_path / "limited", {"diverged": False, "peak_abs_U": "U_max"})
    labels = [h.get_label() for h in figures["pareto.png"].axes[0].get_legend_handles_labels()[0]]
    assert "constraint: peak |U| <= 80 V" in labels


def test_with_no_feasible_trial_the_history_and_tune_md_show_the_least_violating_trials(tmp_path, monkeypatch):
    from wmrsab import figures as shared
    from wmrsab.tune.run import NoFeasibleCandidate

    figures = {}
    save = shared.save
    monkeypatch.setattr(shared, "save", lambda fig, path: figures.setdefault(path.name, fig) and save(fig, path))
    with pytest.raises(NoFeasibleCandidate):
        run(from_dict(small(trials=8, peak=1.0), "t"), tmp_path / "o", workers=2)
    ax = figures["history.png"].axes[0]
    assert ax.get_ylabel() == "least total violation so far (relative to the limits)"
    line = ax.get_lines()[0].get_ydata()
    assert np.isfinite(line).all() and (np.diff(line) <= 0).all() and line[-1] > 0
    text = (tmp_path / "o" / "tune.md").read_text()
    assert "least-violating trials" in text and "| peak_abs_U excess (V) |" in text
    frame = pd.read_parquet(tmp_path / "o" / "trials.parquet")
    least = frame[frame["study"] == "tuner"].sort_values(["violation_peak_abs_U", "trial"]).iloc[0]
    assert f"| {int(least['trial'])} | {least['violation_peak_abs_U']:.3g} |" in text


def test_optunas_views_of_the_feasible_trials_are_drawn_seeded_and_named_in_tune_md(tmp_path):
    from wmrsab.tune import views

    outcome = run(from_dict(small(trials=16, peak=150.0), "t"), tmp_path / "o", workers=2)
    names = [f.name for f in outcome.files]
    assert {"importance.png", "slice.png", "parallel.png"} <= set(names)
    text = (tmp_path / "o" / "tune.md").read_text()
    assert "Optuna's views of the" in text and "valued by their mean e1 (77), m²" in text
    assert "![slice](slice.png)" in text
    again = tmp_path / "again"
    again.mkdir()
    views.draw(outcome.spec, outcome.frame, again)  # PED-ANOVA is deterministic: the same ranking
    assert (again / "importance.png").read_bytes() == (tmp_path / "o" / "importance.png").read_bytes()
    few = outcome.frame.assign(status="infeasible")
    assert views.draw(outcome.spec, few, again) == ([], views.draw(outcome.spec, few, again)[1])
    assert "not drawn: 0 feasible trial(s)" in views.draw(outcome.spec, few, again)[1]


class _FakeRun:
    """What the case figures read of a run: t, q, q_ref, the demanded voltages, the scenario."""

    def __init__(self, scenario, q, u1, u2):
        self.scenario, self.q = scenario, q
        self.t = np.linspace(0.0, 20.0, len(q))
        ang = self.t * 0.1
        self.q_ref = np.column_stack([2 * np.cos(ang), 2 * np.sin(ang), ang])
        self.series = {"U1_raw": u1, "U2_raw": u2}
        self.columns = list(self.series)

    def __getitem__(self, name):
        return self.series[name]


def test_the_case_figures_tell_the_wheels_apart_mark_a_run_leaving_the_view_and_say_a_cut_peak(monkeypatch, tmp_path):
    from wmrsab import figures
    from wmrsab.tune import plots as tune_plots

    kept = {}
    monkeypatch.setattr(figures, "save", lambda fig, path: kept.setdefault(path.name, fig) and path)
    spec = from_dict(small(), "t")
    n = 50
    calm = np.column_stack([np.linspace(0, 2, n), np.zeros(n), np.zeros(n)])
    away = np.column_stack([np.linspace(0, 2, n), np.geomspace(0.01, 1e6, n), np.zeros(n)])  # runs off
    tuned = [_FakeRun(c.scenario, calm, np.full(n, 30.0), np.full(n, -20.0)) for c in spec.cases]
    base = [_FakeRun(c.scenario, away, np.full(n, 1290.0), np.full(n, 5.0)) for c in spec.cases]
    tune_plots.cases(spec, tuned, base, ("tuned", "Table 3"), tmp_path)
    ax = kept["cases_voltages.png"].axes[0]
    colours = {line.get_label(): line.get_color() for line in ax.get_lines()}
    assert colours["tuned U1 (left)"] != colours["tuned U2 (right)"]
    assert "Table 3 peaks at 1.29e+03 V, off the axis" in ax.get_title()
    paths = kept["cases_paths.png"].axes[0]
    ref = next(line for line in paths.get_lines() if line.get_label() == "reference")
    drawn_paths = [line for line in paths.get_lines() if line is not ref and line.get_marker() in ("None", "")]
    assert drawn_paths and ref.get_zorder() > max(line.get_zorder() for line in drawn_paths)
    (mark,) = [line for line in paths.get_lines() if line.get_label() == "leaves the view (diverged)"]
    assert paths.get_ylim()[0] <= mark.get_ydata()[0] <= paths.get_ylim()[1]


def test_period_margin_keeps_the_linearised_period_bound_a_stated_multiple_of_the_period(tmp_path):
    """[constraints] period_margin (issue 36): each trial's value is F - bound / T_c of its gains'
    linearised loop (recomputed here), it decides feasibility, and best.toml keeps the margin."""
    from wmrsab.analysis import linearise

    T_c, F = 0.02, 3.0
    spec = small(
        trials=8, peak=1e6, constraints={"period_margin": F, "delay_margin": 1}, tune={"period": T_c, "polish": 0}
    )
    out = tmp_path / "o"
    run(from_dict(spec, "t"), out)
    df = pd.read_parquet(out / "trials.parquet")
    df = df[df["study"] == "tuner"]
    for _, t in df.head(4).iterrows():
        gains = {k: float(t[f"gains.{k}"]) for k in ("k3", "kb", "kc")}
        lin = linearise(wmrsab.paper_scenario(gains={**gains, "k3": [gains["k3"]] * 2}))
        assert t["violation_period_margin"] == pytest.approx(F - lin.period_bound() / T_c, rel=1e-6, abs=1e-9)
        m = lin.delay_margin(T_c)
        assert t["violation_delay_margin"] == pytest.approx(1 - (-1 if m is None else m))
    cut = df["violation_period_margin"] > 0
    assert cut.any() and (df.loc[cut, "status"] != "ok").all() and (df["status"] == "ok").any()
    best = wmrsab.load(out / "best.toml")
    assert linearise(best).period_bound() >= F * T_c
    assert "period bound at least 3 times the control period" in (out / "tune.md").read_text()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"constraints": {"period_margin": 2.0}}, "period_margin: needs a control period"),
        ({"constraints": {"period_margin": 0.5}, "tune": {"period": 0.01}}, "period_margin: the period bound's"),
        ({"constraints": {"delay_margin": -1}, "tune": {"period": 0.01}}, "delay_margin: whole periods"),
        (
            {"constraints": {"period_margin": 2.0}, "tune": {"period": 0.01},
             "base": {"reference": {"shape": "lemniscate"}}},
            "period_margin (case q0 [-2, 5, 5.5]): reference.shape",
        ),
    ],
)  # fmt: skip
def test_a_margin_the_tune_cannot_judge_is_one_line(extra, message):
    with pytest.raises(ScenarioError) as exc:
        from_dict(small(**extra), "t")
    assert message in str(exc.value)
