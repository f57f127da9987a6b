"""Outputs a reviewer can trust (issue 21): paths inside their waypoints, U_max on screen and on
every voltage panel, figures that say what they show."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

import wmrsab
from wmrsab import reference
from wmrsab.errors import ScenarioError
from wmrsab.reference import build, trajectory
from wmrsab.report import plots

ROOM = [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]


def _cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wmrsab.cli", *args], capture_output=True, text=True, cwd=cwd)


def _room(**keys):
    return wmrsab.paper_scenario(reference={"shape": "waypoints", "points": ROOM, **keys})


@pytest.mark.parametrize("bound", [0.05, 0.1, 0.3])
def test_a_room_path_stays_inside_the_room_and_within_its_corner_bound(bound):
    sc = _room(corner_deviation=bound)
    ref = build(sc)
    q, _ = trajectory(sc, ref, 0.01, 10_000)
    x, y = q[:, 0], q[:, 1]
    # inside the rectangle (a mm of integration error aside), and its distance to the nearest wall
    # never more than the bound
    assert x.min() > -1e-3 and x.max() < 4 + 1e-3 and y.min() > -1e-3 and y.max() < 3 + 1e-3
    to_wall = np.minimum.reduce([np.abs(x), np.abs(4 - x), np.abs(y), np.abs(3 - y)])
    assert to_wall.max() <= bound * 1.01
    # the corners are cut by close to the bound, unless a side is too short for a blend that long
    # (0.3 m: a 3 m side gives each of its corners 1.5 m)
    assert to_wall.max() > 0.9 * bound if bound < 0.3 else to_wall.max() < 0.9 * bound
    assert ref.max_deviation == pytest.approx(to_wall.max(), rel=0.02)


def test_a_closed_path_starts_on_its_first_side_heading_along_it():
    x0, y0, th0 = build(_room()).q0
    assert 0 < x0 < 4 and abs(y0) < 1e-9 and abs(th0) < 1e-4


def test_an_open_path_starts_at_its_first_point_heading_along_the_first_side():
    pts = [[0.0, 0.0], [12.0, 5.0], [12.0, 20.0], [30.0, 20.0]]
    sc = wmrsab.paper_scenario(reference={"shape": "waypoints", "points": pts, "closed": False})
    x0, y0, th0 = build(sc).q0
    assert math.hypot(x0, y0) < 1e-9 and th0 == pytest.approx(math.atan2(5, 12), abs=1e-4)


def test_a_path_leaving_its_bound_is_one_warning_line(monkeypatch):
    # mutation: the fit's allowed slack made negative, so the measured deviation is "too large"
    monkeypatch.setattr(reference, "DEVIATION_SLACK", -0.5)
    with pytest.warns(RuntimeWarning, match=r"leaves the polygon by up to .* reference.corner_deviation = 0.1 m"):
        build(_room())


def test_a_path_that_turns_back_is_refused_naming_the_point():
    sc = wmrsab.paper_scenario(reference={"shape": "waypoints", "points": [[0, 0], [20, 0], [0, 0.1]], "closed": False})
    with pytest.raises(ScenarioError, match=r"reference.points: the path turns back by 179.7 deg at point 1"):
        build(sc)


def test_simulate_prints_the_voltage_demand_against_U_max(tmp_path):
    # the start of (76) that asks for the most (about 206 V), over 10 s
    scenario = tmp_path / "short.toml"
    scenario.write_text("[simulation]\nT = 10.0\n")
    proc = _cli("simulate", "--scenario", str(scenario), "--ic", "4", "-3", "1.5707963", "--out", str(tmp_path / "o"))
    assert proc.returncode == 0, proc.stderr
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("peak |U|")]
    demanded = float(line.split("demanded ")[1].split(" V")[0])
    assert demanded > 100 and "U_max = 40 V" in line
    (warning,) = [ln for ln in proc.stderr.splitlines() if "the law asks for up to" in ln]
    assert f"{demanded:.4g} V" in warning and "applied as asked" in warning


def test_a_run_within_U_max_prints_no_warning(tmp_path):
    scenario = tmp_path / "calm.toml"
    scenario.write_text(
        '[reference]\nshape = "line"\nq0 = [0, 0, 0]\n[initial]\nq = [0, 0, 0]\n[simulation]\nT = 5.0\n'
        "[disturbance]\na1 = 0\nb1 = 0\na2 = 0\nb2 = 0\n"
    )
    proc = _cli("simulate", "--scenario", str(scenario), "--out", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr
    assert "peak |U| demanded" in proc.stdout and "warning" not in proc.stderr


@pytest.fixture
def drawn(monkeypatch):
    """The figures the plot functions save, kept for inspection."""
    figures: dict[str, object] = {}
    save = plots._save

    def keep(fig, path):
        figures[path.name] = fig
        return save(fig, path)

    monkeypatch.setattr(plots, "_save", keep)
    return figures


def _labels(ax) -> list[str]:
    return [h.get_label() for h in ax.get_legend_handles_labels()[0]]


def test_path_figures_draw_the_waypoints_and_cite_the_paper_only_for_its_circle(drawn, tmp_path):
    sc = _room()
    short = wmrsab.with_changes(sc, {"simulation": {"T": 5.0}})
    plots.paper_figures(wmrsab.simulate(short), tmp_path / "room")
    ax = drawn["fig4_path.png"].axes[0]
    assert "waypoints" in _labels(ax) and "waypoint polygon" in _labels(ax)
    assert "(Fig" not in ax.get_title()
    paper = wmrsab.simulate(wmrsab.paper_scenario())
    plots.paper_figures(paper, tmp_path / "paper")
    assert "(Fig 4)" in drawn["fig4_path.png"].axes[0].get_title()


def test_every_voltage_panel_draws_plus_minus_U_max(drawn, tmp_path):
    r = wmrsab.simulate(wmrsab.paper_scenario(simulation={"T": 12.0}))
    plots.paper_figures(r, tmp_path)
    fig = drawn["fig7_voltages.png"]
    for ax in fig.axes:  # the left panels and the zoomed right ones
        levels = sorted(round(float(line.get_ydata()[0]), 9) for line in ax.get_lines() if line.get_linestyle() == "--")
        assert levels == [-40.0, 40.0], ax.get_ylabel()
        assert ax.get_ylabel(), "every panel names its quantity"


def test_wrapped_e2_agrees_with_78_when_the_heading_never_wraps():
    r = wmrsab.simulate(wmrsab.paper_scenario(ic=(1.0, -1.0, math.pi / 2)))  # e_p3 stays within (-pi, pi]
    assert r.turns_off == 0 and np.max(np.abs(r["e_p3"])) < math.pi
    # the compiled running integral against the trapezoidal rule at the 0.05 s samples
    assert r.indices["e2_wrapped"] == pytest.approx(r.indices["e2"], rel=2e-3)


def test_a_robot_settled_a_turn_off_is_flagged_with_e2_wrapped_beside_78(tmp_path):
    from wmrsab.sweep.run import row_of

    r = wmrsab.simulate(wmrsab.paper_scenario(ic=(0.0, 8.0, math.pi / 2)))
    assert r.status == "ok" and r.turns_off == 1
    assert r.indices["e2"] > 30 and r.indices["e2_wrapped"] < 2
    row = row_of(0, r)
    assert row["turns_off"] == 1 and row["e2_wrapped"] == r.indices["e2_wrapped"]
    proc = _cli("simulate", "--ic", "0", "8", "1.5707963", "--out", str(tmp_path / "o"))
    assert "e2 wrapped" in proc.stdout
    (line,) = [ln for ln in proc.stderr.splitlines() if "turn(s) off" in ln]
    assert "+1 turn(s)" in line and "wrapped to (-pi, pi]" in line


def test_a_run_folder_loads_back_and_redraws(tmp_path):
    import json

    from wmrsab.report.output import write_run

    sc = wmrsab.paper_scenario(simulation={"T": 10.0})
    r = wmrsab.simulate(sc)
    write_run(r, tmp_path / "run", figures=False)
    back = wmrsab.Result.load(str(tmp_path / "run"))
    assert back.scenario == sc and back.status == r.status
    assert back.indices == pytest.approx(r.indices, rel=1e-9)
    for name in r.series_names:
        np.testing.assert_allclose(back[name], r[name], rtol=1e-9, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(back.states, r.states, rtol=1e-9, atol=1e-12)
    files = back.plot(str(tmp_path / "again"))  # a str is a folder as well as a Path
    assert {f.name for f in files} >= {"fig4_path.png", "fig7_voltages.png", "H_vs_estimate.png"}
    # every column of series.csv has a unit and a meaning
    docs = json.loads((tmp_path / "run" / "columns.json").read_text())
    header = (tmp_path / "run" / "series.csv").read_text().splitlines()[0].split(",")
    assert list(docs) == header and docs["t"]["unit"] == "s" and docs["U1"]["unit"] == "V"
    assert all(d["unit"] and d["meaning"] for d in docs.values())


def test_wmrsab_plot_redraws_a_folder_and_refuses_one_that_is_not_a_run(tmp_path):
    proc = _cli("simulate", "--out", str(tmp_path / "run"))
    assert proc.returncode == 0, proc.stderr
    proc = _cli("plot", str(tmp_path / "run"), "--out", str(tmp_path / "figs"))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "figs" / "fig4_path.png").is_file()
    proc = _cli("plot", str(tmp_path))
    assert proc.returncode == 1 and proc.stderr.strip().splitlines() == [
        f"wmrsab: error: {tmp_path}: not a run folder (no series.csv, indices.json, scenario.json)"
    ]


def test_simulate_into_a_closed_pipe_ends_quietly(tmp_path):
    proc = subprocess.run(
        f"{sys.executable} -m wmrsab.cli simulate --out {tmp_path / 'o'} | head -1",
        shell=True, capture_output=True, text=True,
    )  # fmt: skip
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr
    assert (tmp_path / "o" / "series.csv").is_file()


def test_compare_json_on_another_reference_prints_no_paper_values_and_writes_no_folder(tmp_path):
    import json

    scenario = tmp_path / "eight.toml"
    scenario.write_text('[reference]\nshape = "lemniscate"\n[initial]\nq = [-0.5, -0.5, 0.0]\n[simulation]\nT = 10.0\n')
    proc = _cli("compare", "--scenario", str(scenario), "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    body = json.loads(proc.stdout)  # strict JSON: no NaN
    assert "printed" not in body and "ratio" not in body and set(body) == {"table5", "table7"}
    assert not (tmp_path / "wmrsab-compare").exists()
    proc = _cli("compare", "--scenario", str(scenario), "--out", str(tmp_path / "c"), cwd=tmp_path)
    assert "(printed)" not in proc.stdout and "peak |U| demanded" in proc.stdout


def test_the_basin_figure_marks_U_max_and_draws_the_reference(drawn, tmp_path):
    from wmrsab.sweep import execute
    from wmrsab.sweep import plots as sweep_plots
    from wmrsab.sweep.spec import from_dict

    spec = from_dict(
        {"base": {"simulation": {"T": 10.0}}, "grid": {"initial.q[0]": [-2.0, 4.0], "initial.q[1]": [-3.0, 5.0]}},
        "test basin",
    )
    frame = execute(spec, tmp_path / "s", workers=1)
    assert frame["exceeds_U_max"].any() and "turns_off" in frame and "e2_wrapped" in frame
    sweep_plots.figures(spec, frame, tmp_path / "s")
    ax = drawn["basin.png"].axes[0]
    labels = _labels(ax)
    assert "reference path" in labels and "asks for more than U_max = 40 V (some run)" in labels
    assert not (tmp_path / "s" / ".lock").exists()  # the finished sweep leaves no lock file
