"""Malformed input and environment faults: a clear line and a non-zero exit, never a wrong
number with exit 0, never a traceback, never a lost or duplicated row."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import run_cli, seeded_cache
from hypothesis import given, settings
from hypothesis import strategies as st

import wmrsab
from wmrsab.errors import ScenarioError, WmrsabError

ROOT = Path(__file__).resolve().parent.parent


def cli(*args, env=None, cwd=ROOT):
    return run_cli(*args, cwd=cwd, env=env)


def one_line(proc) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


SCENARIOS = {
    "T_not_multiple": ("[simulation]\nT = 10.03\n", "simulation.T"),
    "T_below_sample": ("[simulation]\nT = 0.02\n", "simulation.T"),
    "sample_above_T": ("[simulation]\nT = 1.0\nsample = 5.0\n", "simulation.T"),
    "h_above_T": ('[simulation]\nintegrator = "fixed"\nT = 0.05\nh = 0.1\nh_start = 0.1\n', "simulation"),
    "h_max_above_T": ("[simulation]\nT = 0.05\nh_max = 0.1\n", "simulation"),
    "fixed_key_when_adaptive": ("[simulation]\nh = 0.005\n", "simulation.h: applies to integrator = 'fixed' only"),
    "adaptive_key_when_fixed": ('[simulation]\nintegrator = "fixed"\nrtol = 1e-5\n', "simulation.rtol: applies to"),
    "levels_too_many": ("[simulation]\nlevels = 60\n", "simulation.levels"),
    "rtol_nan": ("[simulation]\nrtol = nan\n", "simulation.rtol"),
    "index_tol_zero": ("[simulation]\nindex_tol = 0\n", "simulation.index_tol"),
    "index_tol_when_fixed": (
        '[simulation]\nintegrator = "fixed"\nindex_tol = 1.0\n',
        "simulation.index_tol: applies to",
    ),
    "current_tol_negative": ("[simulation]\ncurrent_tol = -1\n", "simulation.current_tol"),
    "current_tol_when_fixed": (
        '[simulation]\nintegrator = "fixed"\ncurrent_tol = 1.0\n',
        "simulation.current_tol: applies to",
    ),
    "huge_integer": ("[robot]\nm_c = " + "9" * 400 + "\n", "robot.m_c"),
    "list_for_scalar": ("[robot]\nm_c = [32.0, 33.0]\n", "robot.m_c"),
    "T_list": ("[simulation]\nT = [1, 2]\n", "simulation.T"),
    "eps_s_list": ("[simulation]\neps_s = [1, 2]\n", "simulation.eps_s"),
    "h_underflow": ('[simulation]\nintegrator = "fixed"\nh = 1e-320\nh_start = 1e-320\n', "simulation"),
    "tiny_step": ('[simulation]\nintegrator = "fixed"\nh = 1e-7\nh_start = 1e-7\n', "simulation.h"),
    "huge_T": ("[simulation]\nT = 1e6\n", "simulation"),
    "asgrc_nan": ("[asgrc]\nG = nan\n", "asgrc.G"),
    "asgrc_negative": ("[asgrc]\nalpha = [-1, 1, 1]\n", "asgrc.alpha"),
    "deep_nesting": ("x = " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),
    # issue 22, the third round
    "index_tol_subnormal": ("[simulation]\nindex_tol = 5e-324\n", "simulation.index_tol: 5e-324 is subnormal"),
    "L_m_subnormal": ("[motor]\nL_m = 5e-324\n", "motor.L_m: 5e-324 is subnormal"),
    "tolerance_product_flushes": ("[simulation]\natol = 1e-200\nindex_tol = 1e-150\n", "simulation.index_tol: atol x"),
    "h_max_huge": ("[simulation]\nh_max = 1e8\n", "simulation.h_max: must be <= simulation.sample"),
    "h_fixed_huge": ('[simulation]\nintegrator = "fixed"\nh = 1e300\n', "simulation.h: must be <= simulation.sample"),
    "h_max_frozen": ("[simulation]\nh_max = 1e-300\n", "cannot advance t in double precision"),
    "rtol_unreachable": ("[simulation]\nrtol = 1e-300\nlevels = 20\n", "simulation.rtol: must be >= 1e-13"),
    "lemniscate_still": ('[reference]\nshape = "lemniscate"\nOmega = 1e-300\n', "reference.Omega"),
    "lemniscate_huge": ('[reference]\nshape = "lemniscate"\nA = 1e300\n', "figure-eight's centre and amplitudes"),
    "waypoints_1e300": (
        '[reference]\nshape = "waypoints"\npoints = [[0, 0], [1e300, 0], [1e300, 1e154]]\n',
        "reference.points[1]: coordinates must be within",
    ),
    "waypoints_1e12": (
        '[reference]\nshape = "waypoints"\npoints = [[0, 0], [1e12, 0], [1e12, 1e12]]\n',
        "reference.points[1]",
    ),
    "waypoints_1e6": (
        '[reference]\nshape = "waypoints"\npoints = [[0, 0], [1e6, 0], [1e6, 1e6], [0, 1e6]]\n',
        "spline pieces",
    ),
    "waypoints_tiny_square": (
        '[reference]\nshape = "waypoints"\npoints = [[0, 0], [1e-5, 0], [1e-5, 1e-5], [0, 1e-5]]\n',
        "laps",
    ),
    "waypoints_fast": ('[reference]\nshape = "waypoints"\nspeed = 1e7\n', "laps"),
    "waypoints_closed_twice": (
        '[reference]\nshape = "waypoints"\npoints = [[0, 0], [4, 0], [4, 3], [0, 3], [0, 0]]\n',
        "the last point repeats the first",
    ),
    "waypoints_reversal": (
        '[reference]\nshape = "waypoints"\nclosed = false\nspeed = 0.01\npoints = [[0, 0], [3, 0], [1, 0]]\n',
        "the path turns back by 180.0 deg at point 1",
    ),
}


@pytest.mark.parametrize("case", sorted(SCENARIOS))
def test_a_malformed_scenario_is_one_line_and_exit_2(case, tmp_path):
    text, field = SCENARIOS[case]
    f = tmp_path / "s.toml"
    f.write_text(text)
    proc = cli("simulate", "--scenario", str(f), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2, proc.stderr
    assert field in one_line(proc)


def test_the_limits_can_be_lifted_explicitly(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[simulation]\nintegrator = "fixed"\nT = 0.1\nh = 1e-6\nh_start = 1e-6\nsample = 0.05\n')
    assert cli("simulate", "--scenario", str(f), "--out", str(tmp_path / "o")).returncode == 0  # 1e5 steps: allowed
    sc = wmrsab.paper_scenario(simulation={"integrator": "fixed", "h": 1e-6, "h_start": 1e-6})
    with pytest.raises(ScenarioError, match="limit"):
        wmrsab.simulate(sc)


SPECS = {
    "base_not_table": ('base = 5\n[grid]\n"gains.k3" = [35]\n', "[base]"),
    "base_scenario_number": ('[base]\nscenario = 5\n[grid]\n"gains.k3" = [35]\n', "scenario"),
    "base_scenario_empty": ('[base]\nscenario = ""\n[grid]\n"gains.k3" = [35]\n', "scenario"),
    "negative_seed": (
        '[monte_carlo]\nruns = 2\nseed = -1\n[monte_carlo.fields]\n"robot.m_c" = { percent = 5 }\n',
        "seed",
    ),
    "infinite_range": (
        '[monte_carlo]\nruns = 2\n[monte_carlo.fields]\n"robot.m_c" = { uniform = [-1e308, 1e308] }\n',
        "uniform",
    ),
    "overlap": ('[grid]\n"initial.q[0]" = [7, 8]\n"initial.q" = [[1, 1, 0]]\n', "initial.q[0]"),
    "grid_too_big": (
        '[grid]\n"gains.ka" = ['
        + ", ".join(str(0.1 + k) for k in range(1000))
        + ']\n"gains.kb" = ['
        + ", ".join(str(1.0 + k) for k in range(1000))
        + ']\n"gains.kc" = ['
        + ", ".join(str(1.0 + k) for k in range(1000))
        + "]\n",
        "exceed the limit",
    ),
    "runs_too_many": (
        '[monte_carlo]\nruns = 1000000000\n[monte_carlo.fields]\n"robot.m_c" = { percent = 5 }\n',
        "limit",
    ),
    "grid_value_list": ('[grid]\n"robot.m_c" = [[1, 2]]\n', "robot.m_c"),
    "comparison_field": ('[grid]\n"asmdac.k_d" = [0.3, 0.4]\n', "asmdac"),
}


@pytest.mark.parametrize("case", sorted(SPECS))
def test_a_malformed_sweep_spec_is_one_line_and_exit_2(case, tmp_path):
    text, needle = SPECS[case]
    f = tmp_path / "spec.toml"
    f.write_text(text)
    proc = cli("sweep", str(f), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2, proc.stderr
    assert needle in one_line(proc)
    if case == "overlap":
        assert '"initial.q"' in proc.stderr


def test_a_sweep_into_a_locked_folder_is_refused(tmp_path):
    from wmrsab.sweep import Store
    from wmrsab.sweep.spec import load_spec

    spec = tmp_path / "spec.toml"
    spec.write_text('[base.simulation]\nT = 1.0\n[grid]\n"gains.k3" = [35, 70]\n')
    held = Store(tmp_path / "o", load_spec(spec)).lock()  # another sweep, in this process
    try:
        proc = cli("sweep", str(spec), "--out", str(tmp_path / "o"))
    finally:
        held.close()
    assert proc.returncode == 1 and "another sweep is writing" in one_line(proc)
    assert cli("sweep", str(spec), "--out", str(tmp_path / "o")).returncode == 0  # released: it runs


@pytest.mark.slow(reason="two 300-run sweeps race for one folder")
def test_two_sweeps_on_one_folder_never_duplicate_rows(tmp_path):
    spec = tmp_path / "spec.toml"
    starts = ", ".join(str(k / 100) for k in range(300))
    spec.write_text('[grid]\n"initial.q[0]" = [' + starts + "]\n")
    out = tmp_path / "o"
    first = subprocess.Popen(
        [sys.executable, "-m", "wmrsab.cli", "sweep", str(spec), "--out", str(out), "--workers", "1"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.time() + 60
    while not (out / "parts").exists() and time.time() < deadline:
        time.sleep(0.05)
    second = cli("sweep", str(spec), "--out", str(out), "--workers", "1")
    first.communicate(timeout=300)
    assert first.returncode == 0
    assert second.returncode == 1 and "another sweep is writing" in one_line(second)
    import pandas as pd

    rows = pd.read_parquet(out / "results.parquet")
    assert len(rows) == 300 and rows["run"].is_unique


def test_a_damaged_sweep_json_is_one_line(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text('[base.simulation]\nT = 1.0\n[grid]\n"gains.k3" = [35]\n')
    out = tmp_path / "o"
    out.mkdir()
    (out / "sweep.json").write_text('{"digest": "abc", "ru')  # a write cut short
    proc = cli("sweep", str(spec), "--out", str(out))
    assert proc.returncode == 2 and "sweep.json: damaged" in one_line(proc)


@pytest.mark.slow(reason="a compile of the generated C")
def test_a_truncated_library_in_the_cache_is_rebuilt(tmp_path, monkeypatch):
    from wmrsab._runtime.compile import compiled_library
    from wmrsab._runtime.generated import load_model

    monkeypatch.setenv("WMRSAB_CACHE", str(seeded_cache(tmp_path)))
    lib = compiled_library(load_model().root)
    stale = lib.parent / "old-build.so.tmp"
    stale.write_bytes(b"half")
    os.utime(stale, (time.time() - 3600, time.time() - 3600))
    lib.write_bytes(lib.read_bytes()[:1000])  # truncated by a full disk, say
    again = compiled_library(load_model().root)
    assert again == lib and lib.stat().st_size > 1000 and not stale.exists()
    code = "import wmrsab; print(wmrsab.simulate(wmrsab.paper_scenario(simulation={'T': 1.0})).status)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "WMRSAB_CACHE": str(tmp_path)})  # fmt: skip
    assert proc.stdout.strip() == "ok", proc.stderr


@pytest.mark.slow(reason="a compile of the generated C")
def test_an_unwritable_cache_falls_back_with_one_warning(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    f = tmp_path / "s.toml"
    f.write_text("[simulation]\nT = 1.0\n")
    proc = cli("simulate", "--scenario", str(f), "--out", str(tmp_path / "o"), env={"WMRSAB_CACHE": str(blocker)})
    assert proc.returncode == 0, proc.stderr
    warnings = [ln for ln in proc.stderr.splitlines() if "warning" in ln and "no-slip" not in ln]  # traction apart
    assert len(warnings) == 1 and str(blocker) in warnings[0]


@pytest.mark.parametrize("where", ["file", "devnull", "proc"])
def test_an_unusable_out_folder_is_refused_before_the_run(where, tmp_path):
    target = {"file": tmp_path / "a-file", "devnull": Path("/dev/null"), "proc": Path("/proc/wmrsab-out")}[where]
    if where == "file":
        target.write_text("x")
    proc = cli("simulate", "--out", str(target))
    assert proc.returncode == 1 and str(target) in one_line(proc)
    assert "indices (77)-(80)" not in proc.stdout  # refused before the run, not after it


def test_an_unknown_engine_is_refused():
    from wmrsab._runtime.engine import engine

    with pytest.raises(WmrsabError, match="vmm"):
        engine("vmm")


def test_a_heading_in_degrees_is_warned_and_help_says_radians(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[simulation]\nT = 1.0\n")
    proc = cli("simulate", "--scenario", str(f), "--ic", "1", "-1", "90", "--out", str(tmp_path / "o"))
    assert proc.returncode == 0 and "radians" in proc.stderr
    assert "radians" in cli("simulate", "--help").stdout


SCENARIO_KEYS = [(e["section"], e["key"]) for e in wmrsab.scenario.entries() if e["section"]]
VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4),
    max_leaves=8,
)


@settings(max_examples=300, deadline=None)
@given(key=st.sampled_from(SCENARIO_KEYS), value=VALUES.filter(lambda v: v is not None))
def test_any_value_of_any_key_validates_or_is_one_scenario_error(key, value):
    section, name = key
    try:
        wmrsab.with_changes(wmrsab.Scenario(), {section: {name: value}})
    except ScenarioError as exc:
        assert "\n" not in str(exc)


@pytest.mark.slow(reason="kills a running sweep and waits for its workers")
def test_kill_9_of_a_sweep_leaves_no_worker_behind(tmp_path):
    import signal

    spec = tmp_path / "spec.toml"
    spec.write_text('[grid]\n"initial.q[0]" = [' + ", ".join(str(k / 1000) for k in range(4000)) + "]\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "wmrsab.cli", "sweep", str(spec), "--out", str(tmp_path / "o"), "--workers", "2"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    deadline = time.time() + 60
    while not list((tmp_path / "o").glob("parts/part-*.parquet")) and time.time() < deadline:
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    for _ in range(50):  # the fork server and its workers follow their parent
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    pytest.fail("processes of the killed sweep are still running")


@pytest.mark.slow(reason="a long compiled run, interrupted")
def test_ctrl_c_ends_a_long_compiled_run_promptly(tmp_path):
    import signal

    f = tmp_path / "long.toml"
    # 2e8 fixed steps, minutes: the signal lands inside the compiled integration on any machine
    f.write_text('[simulation]\nT = 20000.0\nsample = 1.0\nintegrator = "fixed"\nh = 1e-4\n')
    proc = subprocess.Popen(
        [sys.executable, "-m", "wmrsab.cli", "simulate", "--scenario", str(f), "--allow-large", "--out", str(tmp_path / "o")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(2.5)  # past the start-up, inside the compiled integration
    sent = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "interrupted" in err
    assert time.perf_counter() - sent < 2.0


def test_ctrl_c_inside_a_casadi_call_is_an_interrupt_not_a_traceback(monkeypatch, capsys):
    """CasADi's SWIG wrapper reports a Ctrl-C that lands inside a call as a SystemError chained to
    the KeyboardInterrupt (seen in CI: exit 1 with a traceback); an unrelated SystemError stays one."""
    from wmrsab import cli
    from wmrsab._runtime import generated

    def interrupted_call() -> None:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise SystemError("<method 'get' of 'dict' objects> returned a result with an exception set")  # noqa: B904

    monkeypatch.setattr(generated, "refuse_other_checkout", interrupted_call)
    assert cli.main(["simulate"]) == 130
    assert capsys.readouterr().err.strip() == "wmrsab: interrupted"

    def other() -> None:
        raise SystemError("a real bug")

    monkeypatch.setattr(generated, "refuse_other_checkout", other)
    with pytest.raises(SystemError, match="a real bug"):
        cli.main(["simulate"])
