"""Hostile input, round 4 (issue 33): each reproducer gets one line naming the cause and its exit code."""

from __future__ import annotations

import re

import pytest
from conftest import ROOT, run_cli


@pytest.mark.parametrize("address", ["tcp://localhost", "foo://host:1", "not-a-url"])
@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_a_malformed_scheduler_address_is_one_line_and_exit_2(tmp_path, address, command):
    pytest.importorskip("distributed")
    spec = ROOT / "examples" / ("sweep-ics.toml" if command == "sweep" else "tune-pareto.toml")
    proc = run_cli(command, spec, "--out", tmp_path / "o", "--scheduler", address)
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and f"--scheduler {address!r}: not a Dask scheduler address" in last, proc.stderr
    assert "Traceback" not in proc.stderr


def _spec(search: dict) -> dict:
    return {
        "base": {"simulation": {"T": 2.0}},
        "search": search,
        "objective": {"minimize": ["e1"]},
        "tune": {"trials": 2, "mujoco": False, "baseline": False},
    }


@pytest.mark.parametrize(
    "search, needle",
    [
        ({"controller.seed": {"low": 0, "high": 1e30}}, "within +-2^53"),  # it died writing trials.parquet
        ({"controller.period": {"low": 0.001, "high": 0.01}}, "cannot be searched"),  # trial 0 was refused mid-run
    ],
)
def test_a_search_the_trials_cannot_hold_is_refused_before_any_run(search, needle):
    from wmrsab.errors import ScenarioError
    from wmrsab.tune import from_dict

    with pytest.raises(ScenarioError, match=re.escape(needle)) as exc:
        from_dict(_spec(search), "spec.toml")
    assert str(exc.value).startswith("spec.toml [search]") and "\n" not in str(exc.value)


@pytest.fixture(scope="module")
def a_tune(tmp_path_factory):
    """A finished two-trial tune (T = 2 s): its folder."""
    from wmrsab.tune import from_dict, run

    out = tmp_path_factory.mktemp("tune") / "t"
    spec = _spec({"gains.k3": {"low": 30.0, "high": 90.0}})
    spec["constraints"] = {"peak_abs_U": 1e6}
    run(from_dict(spec, "t"), out)
    return out, spec


@pytest.mark.parametrize(
    "damage, needle",
    [
        (lambda b: b.replace(b"\n", b"\n{garbled\n", 1), "line 2 is not JSON"),
        (lambda b: b + b"junk appended\n", "is not JSON"),
        (lambda b: b + b'{"op_code": 99, "worker_id": "x"}\n', "op_code: must be at most 9, got 99"),
        (lambda b: b + bytes(range(256)) + b"\n", "is not JSON"),
    ],
)
def test_resuming_a_tune_whose_journal_is_damaged_is_one_line_and_exit_2(tmp_path, a_tune, damage, needle):
    import shutil

    folder, spec = a_tune
    out = tmp_path / "t"
    shutil.copytree(folder, out)
    journal = out / "journal.log"
    journal.write_bytes(damage(journal.read_bytes()))
    toml = tmp_path / "spec.toml"
    toml.write_text(_toml(spec))
    proc = run_cli("tune", toml, "--out", out, "--trials", "3")
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and needle in last and "journal.log: damaged" in last, proc.stderr
    assert "Traceback" not in proc.stderr and (out / "trials.parquet").is_file()


def _toml(spec: dict) -> str:
    lines = []
    for table, body in spec.items():
        if table == "search":
            for field, bounds in body.items():
                lines.append(f'[search."{field}"]')
                lines += [f"{k} = {v!r}" for k, v in bounds.items()]
            continue
        nested = {k: v for k, v in body.items() if isinstance(v, dict)}
        flat = {k: v for k, v in body.items() if not isinstance(v, dict)}
        if flat:
            lines.append(f"[{table}]")
            lines += [f"{k} = {_value(v)}" for k, v in flat.items()]
        for k, v in nested.items():
            lines.append(f"[{table}.{k}]")
            lines += [f"{kk} = {_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def _value(v) -> str:
    import json

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return json.dumps(v) if isinstance(v, str) else repr(v)


@pytest.fixture(scope="module")
def a_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("run") / "r"
    scenario = folder.parent / "s.toml"
    scenario.write_text("[simulation]\nT = 2.0\n")
    proc = run_cli("simulate", "--scenario", scenario, "--out", folder)
    assert proc.returncode == 0, proc.stderr
    return folder


def _drop_column(text: str, name: str) -> str:
    rows = [r.split(",") for r in text.splitlines()]
    k = rows[0].index(name)
    return "\n".join(",".join(r[:k] + r[k + 1 :]) for r in rows) + "\n"


def _damaged_copy(tmp_path, a_run, name: str, change) -> object:
    import shutil

    folder = tmp_path / "r"
    shutil.copytree(a_run, folder)
    path = folder / name
    path.write_text(change(path.read_text()))
    return folder


@pytest.mark.parametrize(
    "name, change, needle",
    [
        ("indices.json", lambda s: "[]", "damaged, the file: must be object, got []"),
        ("indices.json", lambda s: s.replace('"status": "ok"', '"status": "fine"'), "status: must be one of ok, diverged"),
        ("series.csv", lambda s: s + "\n".join(s.splitlines()[1:4]) + "\n", "t does not increase at row"),
        ("series.csv", lambda s: _drop_column(s, "U1"), "damaged, no series 'U1' in this proposed run, which the figures draw"),
    ],
)  # fmt: skip
def test_plot_on_a_damaged_run_folder_is_one_line(tmp_path, a_run, name, change, needle):
    """indices.json [] or a status that is none, rows appended (t going backwards: it was loaded
    and plotted), a column the figures need cut away: one line and exit 2, never a traceback."""
    folder = _damaged_copy(tmp_path, a_run, name, change)
    proc = run_cli("plot", folder, "--out", tmp_path / "figs")
    last = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
    assert proc.returncode == 2 and needle in last, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("plant", ["analytic", "mujoco"])
@pytest.mark.parametrize(
    "change",
    [
        "[gains]\nk3 = 1e300\n",
        "[controller]\nnoise_pose = [1e6, 1e6, 1e6]\n",
        "[controller]\nnoise_speed = [1e300, 1e300]\n",
    ],
)
def test_a_sampled_run_that_diverges_at_its_first_update_exits_4_with_its_files(tmp_path, plant, change):
    """It raised ValueError (zero-size array) on the analytic plant and IndexError on MuJoCo, with
    only series.csv written: now the start is its one sample and every file is written."""
    if plant == "mujoco":
        pytest.importorskip("mujoco")
    scenario = tmp_path / "s.toml"
    text = "[simulation]\nT = 1.0\n" + change
    text = (
        text.replace("[controller]\n", "[controller]\nperiod = 0.01\n")
        if "[controller]" in text
        else (text + "[controller]\nperiod = 0.01\n")
    )
    scenario.write_text(text)
    proc = run_cli("simulate", "--plant", plant, "--scenario", scenario, "--out", tmp_path / "o")
    assert proc.returncode == 4 and "diverged at t = 0 s" in proc.stdout, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert {p.name for p in (tmp_path / "o").iterdir()} >= {"series.csv", "indices.json", "scenario.json"}


def test_an_export_whose_path_tables_are_large_says_their_size_in_one_line(tmp_path, monkeypatch):
    """A 200,001-row logged path wrote a 170 MB reference.h in 2.5 min without a word: the size of
    the tables is said first (here with the threshold lowered to the waypoint example's tables)."""
    import shutil

    import wmrsab
    from wmrsab import export as ex

    if not shutil.which("gcc"):
        pytest.skip("needs gcc")
    monkeypatch.setattr(ex, "LARGE_TABLE_BYTES", 1000)
    sc = wmrsab.with_changes(wmrsab.load(ROOT / "examples" / "waypoints.toml"), {"controller": {"period": 0.01}})
    with pytest.warns(RuntimeWarning, match=r"spline pieces take [\d.]+ MB of read-only tables in reference.h"):
        ex.export(sc, tmp_path / "exp")


def test_a_period_that_does_not_fit_the_scenario_names_the_file(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text("[controller]\nperiod = 0.03\n[simulation]\nT = 0.02\nsample = 0.01\nh_max = 0.01\n")
    proc = run_cli("simulate", "--scenario", scenario, "--out", tmp_path / "o")
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and last.startswith(
        f"wmrsab: error: {scenario}: controller.period: must be <= simulation.T"
    )


def test_a_sweep_whose_period_does_not_fit_names_the_spec_and_the_run_before_running(tmp_path):
    """Run 0 was refused mid-sweep naming neither the spec nor the run."""
    spec = tmp_path / "s.toml"
    spec.write_text('[base.simulation]\nT = 2.0\n[grid]\n"controller.period" = [0.01, 3.0]\n')
    proc = run_cli("sweep", spec, "--out", tmp_path / "o")
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and f"{spec} (run 1): controller.period: must be <= simulation.T" in last, proc.stderr
    assert not (tmp_path / "o" / "results.parquet").exists()


def test_a_sampled_sweep_run_that_diverges_at_its_first_update_is_a_row(tmp_path):
    """It raised ValueError (zero-size array) in result.py, as the single run did."""
    import pandas as pd

    spec = tmp_path / "s.toml"
    spec.write_text(
        '[base.simulation]\nT = 1.0\n[base.controller]\nperiod = 0.01\n[grid]\n"gains.k3" = [1e300, 70.0]\n'
    )
    proc = run_cli("sweep", spec, "--out", tmp_path / "o")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    rows = pd.read_parquet(tmp_path / "o" / "results.parquet").sort_values("run")
    assert list(rows["status"]) == ["diverged", "ok"]


def test_compare_s_refusal_of_a_sampled_scenario_names_the_file(tmp_path):
    scenario = tmp_path / "c.toml"
    scenario.write_text("[simulation]\nT = 2.0\n[controller]\nperiod = 0.01\n")
    proc = run_cli("compare", "--scenario", scenario, "--out", tmp_path / "o")
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and last.startswith(f"wmrsab: error: {scenario}: controller.period:"), proc.stderr


def test_a_vanishing_corner_deviation_is_said_in_a_short_number(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text(
        '[reference]\nshape = "waypoints"\npoints = [[0, 0], [2, 0], [2, 2]]\ncorner_deviation = 1e-300\n'
    )
    proc = run_cli("simulate", "--scenario", scenario, "--out", tmp_path / "o")
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2 and "spline pieces" in last and len(last) < 400, last
