"""Sweeps: spec expansion and errors, resumable Parquet output, divergent rows, Dask with a killed worker."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest

from wmrsab.errors import ScenarioError
from wmrsab.sweep import execute
from wmrsab.sweep.spec import from_dict, load_spec

ROOT = Path(__file__).resolve().parents[1]
SHORT = {"simulation": {"T": 10.0}}


def test_example_spec_expands_to_the_18_runs_of_76_times_k3():
    sw = load_spec(ROOT / "examples" / "sweep-ics.toml")
    assert len(sw) == 18
    assert {sc.gains.k3 for sc in sw.scenarios} == {(35.0, 35.0), (70.0, 70.0), (140.0, 140.0)}
    from wmrsab.scenario import PAPER_STARTS_76

    assert {tuple(round(v, 9) for v in sc.initial.q) for sc in sw.scenarios} == {
        tuple(round(v, 9) for v in q) for q in PAPER_STARTS_76
    }


def test_monte_carlo_is_seeded_and_percent_is_around_the_base():
    spec = {
        "monte_carlo": {
            "runs": 50,
            "seed": 3,
            "fields": {"robot.m_c": {"percent": 10}, "motor.R_m": {"normal": [1.6, 0.01]}},
        }
    }
    a, b = from_dict(spec, "t"), from_dict(spec, "t")
    assert a.values == b.values and a.digest == b.digest
    c = from_dict({"monte_carlo": {**spec["monte_carlo"], "seed": 4}}, "t")
    assert c.values != a.values and c.digest != a.digest
    m = [sc.robot.m_c for sc in a.scenarios]
    assert 32 * 0.9 <= min(m) < max(m) <= 32 * 1.1


@pytest.mark.parametrize(
    ("spec", "needle"),
    [
        ({"grid": {"robot.mass": [1, 2]}}, '"robot.mass"'),
        ({"grid": {"gains.k3": []}}, '"gains.k3" must be a non-empty list'),
        ({"grid": {}}, "at least one field"),
        ({"grid": {"simulation.variant": ["derived"]}}, "not numeric"),
        ({"grid": {"initial.q[3]": [1.0]}}, "index out of range"),
        ({"grid": {"robot.m_c": [-1.0]}}, "robot.m_c: must be > 0"),
        ({"monte_carlo": {"runs": 3, "fields": {"robot.m_c": {"triangular": [1, 2]}}}}, "expected one of"),
        ({"monte_carlo": {"runs": 3, "fields": {"robot.m_c": {"uniform": [3, 2]}}}}, "low <= high"),
        ({"monte_carlo": {"runs": 0, "fields": {"robot.m_c": {"percent": 5}}}}, "runs must be a positive integer"),
        ({"sweep": {}}, "unknown table"),
    ],
)
def test_bad_specs_name_the_problem(spec, needle):
    with pytest.raises(ScenarioError) as err:
        from_dict(spec, "spec.toml")
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_bad_spec_on_the_command_line_is_one_line_and_exit_2(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('[grid]\n"gains.k9" = [1, 2]\n')
    proc = subprocess.run(
        [sys.executable, "-m", "wmrsab.cli", "sweep", str(f), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "gains.k9" in proc.stderr and "Traceback" not in proc.stderr


def test_resume_computes_only_missing_runs_and_refuses_another_spec(tmp_path):
    sw = from_dict({"base": SHORT, "grid": {"gains.k3": [35, 70], "initial.q[0]": [-1.0, 0.0, 1.0]}}, "t")
    out = tmp_path / "sweep"
    first = execute(sw, out, workers=1)
    assert sorted(first["run"]) == list(range(6))
    parts = sorted((out / "parts").glob("part-*.parquet"))
    lost = pd.read_parquet(parts[-1])["run"].tolist()
    parts[-1].unlink()  # as if the sweep had been interrupted before the last batch
    seen = []
    again = execute(sw, out, workers=1, progress=lambda done, total: seen.append(done))
    assert seen[0] == 6 - len(lost)  # only the lost runs were computed again
    assert sorted(again["run"]) == list(range(6)) and again["run"].is_unique
    pd.testing.assert_frame_equal(first, again, check_exact=False, rtol=1e-12)
    other = from_dict({"base": SHORT, "grid": {"gains.k3": [35, 140]}}, "other.toml")
    with pytest.raises(ScenarioError, match="different sweep spec"):
        execute(other, out, workers=1)


def test_results_keep_one_row_per_run_the_last_written_in_run_order(tmp_path):
    from wmrsab.sweep.run import Store

    sw = from_dict({"base": SHORT, "grid": {"gains.k3": [35, 70, 105]}}, "t")
    store = Store(tmp_path / "s", sw)

    def row(run: int, e1: float) -> dict:  # the columns every part holds (a part without them is refused)
        return {"run": run, "status": "ok", "e1": e1, "e2": 0.0, "e3": 0.0, "e4": 0.0}

    store.write([row(2, 2.0), row(0, 0.0), row(1, 1.0)])
    store.write([row(1, 10.0)])  # a part rewritten after an interruption repeats a run
    for table in (store.results(), store.results(only_written=True)):
        frame = table.to_pandas()
        assert frame["run"].tolist() == [0, 1, 2] and frame["e1"].tolist() == [0.0, 10.0, 2.0]
        assert frame["gains.k3"].tolist() == [35.0, 70.0, 105.0]


def test_a_divergent_run_is_a_row_not_a_crash(tmp_path):
    base = {
        "simulation": {"T": 5.0, "sample": 0.25, "integrator": "fixed", "t_start": 0.0, "refine_on_divergence": False}
    }
    sw = from_dict({"base": base, "grid": {"simulation.h": [0.025, 0.25]}}, "t")
    rows = execute(sw, tmp_path / "d", workers=2).set_index("simulation.h")
    assert rows.loc[0.25, "status"] == "diverged" and rows.loc[0.025, "status"] != "diverged"
    assert pd.isna(rows.loc[0.25, "e1"]) and pd.isna(rows.loc[0.25, "settling_time"])


@pytest.fixture
def cluster():
    distributed = pytest.importorskip("distributed")
    env = {"PYTHONPATH": str(ROOT)}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    cl = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        yield cl
    finally:
        cl.close()
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def test_example_sweep_on_a_dask_scheduler_on_loopback(cluster, tmp_path):
    out = tmp_path / "ics"
    cmd = [
        sys.executable,
        "-m",
        "wmrsab.cli",
        "sweep",
        str(ROOT / "examples" / "sweep-ics.toml"),
        "--out",
        str(out),
        "--scheduler",
        cluster.scheduler_address,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    rows = pd.read_parquet(out / "results.parquet")
    assert len(rows) == 18 and rows["run"].is_unique
    assert set(rows.columns) >= {
        "e1",
        "e2",
        "e3",
        "e4",
        "status",
        "peak_abs_U",
        "final_position_error",
        "settling_time",
        "gains.k3",
    }


def _slow_sweep_of_40():
    """Runs slow enough (h = 2.5 ms) that the sweep is still going when a worker is killed."""
    return from_dict(
        {
            "base": {"simulation": {"integrator": "fixed", "h": 0.0025, "h_start": 0.0025}},
            "grid": {"gains.k3": [30 + 5 * k for k in range(40)]},
        },
        "t",
    )


def _wait_for_a_first_part(out: Path) -> None:
    deadline = time.time() + 120
    while not list((out / "parts").glob("part-*.parquet")) and time.time() < deadline:
        time.sleep(0.02)


def test_a_killed_dask_worker_does_not_lose_rows(cluster, tmp_path):
    from distributed import Client

    sw = _slow_sweep_of_40()
    out = tmp_path / "killed"
    result = {}
    th = threading.Thread(
        target=lambda: result.setdefault("rows", execute(sw, out, scheduler=cluster.scheduler_address))
    )
    th.start()
    _wait_for_a_first_part(out)
    with Client(cluster.scheduler_address) as c:
        pids = c.run(os.getpid)
    victim = next(iter(pids.values()))
    os.kill(victim, signal.SIGKILL)
    th.join(timeout=600)
    rows = result["rows"]
    assert len(rows) == 40 and sorted(rows["run"]) == list(range(40))
    assert set(rows["status"]) <= {"ok"}
    with Client(cluster.scheduler_address) as c:
        assert victim not in c.run(os.getpid).values()  # the worker really died (its nanny restarted it)


@pytest.mark.slow(reason="waits for a killed worker to be noticed")
def test_a_dead_local_worker_is_one_clear_error_and_a_rerun_finishes(tmp_path):
    psutil = pytest.importorskip("psutil")
    from wmrsab.sweep import SweepWorkerLost

    sw = _slow_sweep_of_40()
    out = tmp_path / "local"
    caught = {}

    def go():
        try:
            execute(sw, out, workers=2)
        except SweepWorkerLost as exc:
            caught["error"] = str(exc)

    th = threading.Thread(target=go)
    th.start()
    _wait_for_a_first_part(out)
    servers = [p for p in psutil.Process().children(recursive=True) if "forkserver" in " ".join(p.cmdline())]
    workers = [c for s in servers for c in s.children()]
    assert workers
    workers[0].kill()
    th.join(timeout=600)
    msg = caught["error"]
    assert "worker process died" in msg and "runs are saved" in msg and "rerun" in msg and "\n" not in msg
    saved = len(pd.read_parquet(out / "parts"))
    assert 0 < saved < 40
    rows = execute(sw, out, workers=2)
    assert sorted(rows["run"]) == list(range(40))


@pytest.mark.slow(reason="waits for a killed worker to be noticed")
def test_a_dead_worker_forked_by_the_cli_is_one_clear_error_and_a_rerun_finishes(tmp_path):
    """The CLI runs no thread (its progress bar redraws per batch), so its workers are forked
    directly, not from a fork server; the test above runs the sweep in a thread (the fork server)."""
    psutil = pytest.importorskip("psutil")
    spec = tmp_path / "slow.toml"
    n = 160  # batches of 20 runs at h = 2.5 ms: several seconds in all, so the sweep is still going
    spec.write_text(
        '[base.simulation]\nintegrator = "fixed"\nh = 0.0025\nh_start = 0.0025\n'
        '[grid]\n"gains.k3" = [' + ", ".join(str(30 + 0.5 * k) for k in range(n)) + "]\n"
    )
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "wmrsab.cli", "sweep", str(spec), "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_a_first_part(out)
        parent = psutil.Process(proc.pid)
        workers = [c for c in parent.children() if c.cmdline() == parent.cmdline()]  # forked: same command
        assert len(workers) == 2 and not any("forkserver" in " ".join(c.cmdline()) for c in parent.children())
        workers[0].kill()
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 5, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "worker process died" in lines[0] and "rerun" in lines[0], err
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert sorted(pd.read_parquet(out / "results.parquet")["run"]) == list(range(n))


def test_settling_counts_a_heading_error_of_2_pi_as_settled():
    """From [0, 3, 0] the robot turns once more than the reference: e_p3 -> 2 pi, tracking is fine."""
    from wmrsab.scenario import Scenario, with_changes
    from wmrsab.sweep import run_row

    row = run_row(0, with_changes(Scenario(), {"initial": {"q": [0.0, 3.0, 0.0]}}))
    assert row["final_heading_error"] < 0.05 and row["final_position_error"] < 0.05
    assert row["settling_time"] < 100.0


@pytest.mark.parametrize("period", [0.0, 0.01])
@pytest.mark.parametrize("saturation", [True, False])
def test_a_sweep_honours_saturation_and_the_period_of_its_base(tmp_path, saturation, period):
    """Every branch a user can take: a base that sets saturation and one that does not, continuous
    and sampled. Table 3's gains from (4, -3, pi/2) ask for well over U_max: with saturation the
    applied voltage stays at U_max, without it the law's demand is applied as asked."""
    base = {"simulation": {"T": 2.0, "saturation": saturation}, "initial": {"q": [4.0, -3.0, 1.5707963267948966]}}
    if period:
        base["controller"] = {"period": period}
    sw = from_dict({"base": base, "grid": {"gains.k3": [35.0, 70.0]}}, "t")
    rows = execute(sw, tmp_path / "s", workers=1)
    assert len(rows) == 2 and set(rows["status"]) == {"ok"}
    assert rows["exceeds_U_max"].all() and (rows["peak_abs_U"] > 40.0).all()
    if saturation:
        assert (rows["peak_abs_U_applied"] <= 40.0 + 1e-9).all()
    else:
        assert (rows["peak_abs_U_applied"] == rows["peak_abs_U"]).all()
    assert rows["chatter_rms"].notna().all() == bool(period)  # the sampled loop's own figure
