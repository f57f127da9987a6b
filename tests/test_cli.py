"""The command line: outputs of a run, and one-line errors with exit code 2 for bad input."""

import json
from pathlib import Path

import pytest
from conftest import run_cli

ROOT = Path(__file__).resolve().parent.parent


def run(*args, cwd=ROOT):
    return run_cli(*args, cwd=cwd)


BAD = {
    "syntax": ("[gains\nk3 = 70\n", "TOML syntax error"),
    "unknown_key": ("[gains]\nk9 = 1\n", "gains.k9"),
    "unknown_section": ("[gainz]\nk3 = 1\n", "[gainz]"),
    "wrong_type": ('[gains]\nk3 = "fast"\n', "gains.k3"),
    "non_finite": ("[robot]\nm_c = nan\n", "robot.m_c"),
    "non_physical_r_w": ("[robot]\nr_w = 0.0\n", "robot.r_w"),
    "non_physical_L_m": ("[motor]\nL_m = -0.001\n", "motor.L_m"),
    "negative_gain": ("[gains]\nk1 = [0.4, -0.4]\n", "gains.k1"),
    "bad_variant": ('[simulation]\nvariant = "exact"\n', "simulation.variant"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_is_one_line_and_exit_2(case, tmp_path):
    text, field = BAD[case]
    f = tmp_path / f"{case}.toml"
    f.write_text(text)
    proc = run("simulate", "--scenario", str(f), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and str(f) in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_missing_file_names_the_path(tmp_path):
    proc = run("simulate", "--scenario", str(tmp_path / "nope.toml"))
    assert proc.returncode == 2 and "nope.toml" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_non_finite_initial_posture(tmp_path):
    proc = run("simulate", "--ic", "nan", "0", "0", "--out", str(tmp_path))
    assert proc.returncode == 2 and "initial.q" in proc.stderr


@pytest.mark.smoke
def test_simulate_writes_indices_series_and_figures(tmp_path):
    f = tmp_path / "short.toml"
    f.write_text("[simulation]\nT = 5.0\n")
    proc = run("simulate", "--scenario", str(f), "--ic", "1", "-1", "1.5707963", "--out", str(tmp_path / "o"))
    assert proc.returncode == 0, proc.stderr
    data = json.loads((tmp_path / "o" / "indices.json").read_text())
    assert set(data["indices"]) == {"e1", "e2", "e3", "e4", "e2_wrapped"} and data["status"] == "ok"
    assert (tmp_path / "o" / "series.csv").read_text().startswith("t,x,y,theta")
    assert {p.name for p in (tmp_path / "o").glob("*.png")} >= {"fig4_path.png", "fig7_voltages.png"}
    assert "e1" in proc.stdout


def test_diverged_run_still_saves_its_series(tmp_path):
    f = tmp_path / "coarse.toml"
    f.write_text(
        '[simulation]\nintegrator = "fixed"\nh = 0.25\nh_start = 0.25\nsample = 0.25\nrefine_on_divergence = false\n'
    )
    proc = run("simulate", "--scenario", str(f), "--out", str(tmp_path / "o"))
    assert proc.returncode == 4 and "diverged at t =" in proc.stdout
    assert json.loads((tmp_path / "o" / "indices.json").read_text())["status"] == "diverged"
    assert len((tmp_path / "o" / "series.csv").read_text().splitlines()) > 2


def test_main_in_process_leaves_warnings_and_the_environment_as_it_found_them(tmp_path, capsys):
    import os
    import warnings

    from wmrsab.cli import main

    before = warnings.showwarning
    os.environ.pop("WMRSAB_ALLOW_LARGE", None)
    assert main(["simulate", "--allow-large", "--ic", "1", "-1", "1.5707963", "--out", str(tmp_path / "o")]) == 0
    assert warnings.showwarning is before and "WMRSAB_ALLOW_LARGE" not in os.environ
    assert "peak |U| demanded" in capsys.readouterr().out


@pytest.mark.parametrize("extra", [[], ["--scenario", str(ROOT / "examples" / "sampled-1khz.toml")]])
def test_a_run_is_planned_once_and_its_feasibility_computed_once(tmp_path, monkeypatch, extra):
    """`wmrsab simulate` builds the reference, the parameter vector and the initial state once (the
    plan) and computes what tracking the reference would demand once, for the warning before the run
    and the run folder's summary (each was built two to four times across the way through a run)."""
    import wmrsab.plan as plan_module
    import wmrsab.reference as reference_module
    from wmrsab import cli

    counts = {"build": 0, "build_reference": 0, "feasibility": 0, "parameter_vector": 0, "initial_state": 0}

    def counted(module, name):
        original = getattr(module, name)

        def wrapper(*a, **k):
            counts[name] += 1
            return original(*a, **k)

        monkeypatch.setattr(module, name, wrapper)

    counted(plan_module, "parameter_vector")
    counted(plan_module, "initial_state")
    counted(plan_module, "build_reference")
    counted(reference_module, "build")  # any other caller, importing it where it runs
    counted(reference_module, "feasibility")
    import wmrsab.figures

    monkeypatch.setattr(wmrsab.figures, "_dense_start", lambda r, zoom: None)  # the zoom's own short re-run
    assert cli.main(["simulate", *extra, "--out", str(tmp_path / "run")]) == 0
    assert counts == {"build": 0, "build_reference": 1, "feasibility": 1, "parameter_vector": 1, "initial_state": 1}
