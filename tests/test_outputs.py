"""Outputs a reviewer can trust (issue 21): paths inside their waypoints, U_max on screen and on
every voltage panel, figures that say what they show."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, run_cli

import wmrsab
from wmrsab import figures as plots
from wmrsab import reference
from wmrsab.errors import ScenarioError
from wmrsab.reference import build, trajectory

ROOM = [[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]]


def _cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return run_cli(*args, cwd=cwd)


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
    assert "peak |U| demanded" in proc.stdout and "U_max" not in proc.stderr
    # the start from rest asks a current step the ground cannot transmit: that is said, in one line
    assert [ln for ln in proc.stderr.splitlines() if "warning" in ln] == [
        ln for ln in proc.stderr.splitlines() if "leaves the no-slip model" in ln
    ]


@pytest.fixture
def drawn(monkeypatch):
    """The figures the plot functions save, kept for inspection."""
    figures: dict[str, object] = {}
    save = plots.save

    def keep(fig, path):
        figures[path.name] = fig
        return save(fig, path)

    monkeypatch.setattr(plots, "save", keep)  # every figure of the package is saved through it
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


@pytest.mark.parametrize("period", [0.0, 0.01])
def test_result_save_is_the_inverse_of_result_load(tmp_path, period):
    """A folder for Result.load needed the CLI or an internal function (issue 35)."""
    sc = wmrsab.paper_scenario(simulation={"T": 5.0}, controller={"period": period})
    r = wmrsab.simulate(sc)
    files = r.save(tmp_path / "run")
    assert {f.name for f in files} == {"series.csv", "indices.json", "scenario.json"}
    back = wmrsab.Result.load(tmp_path / "run")
    assert back.scenario == sc and back.status == r.status and back.message == r.message
    assert back.indices == pytest.approx(r.indices, rel=1e-9)
    for name in r.series_names:
        np.testing.assert_allclose(back[name], r[name], rtol=1e-9, atol=1e-12, err_msg=name)
    back.save(tmp_path / "again")  # and round again: the same files
    assert (tmp_path / "again" / "series.csv").read_text() == (tmp_path / "run" / "series.csv").read_text()


def test_wmrsab_plot_redraws_a_folder_and_refuses_one_that_is_not_a_run(tmp_path):
    proc = _cli("simulate", "--out", str(tmp_path / "run"))
    assert proc.returncode == 0, proc.stderr
    proc = _cli("plot", str(tmp_path / "run"), "--out", str(tmp_path / "figs"))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "figs" / "fig4_path.png").is_file()
    proc = _cli("plot", str(tmp_path))
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [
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
    assert "printed" not in body and "ratio" not in body and set(body) == {"table5", "table7", "status"}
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


def test_asmdac_kinematic_law_alone_matches_an_independent_integration():
    """(82)-(84) with (v, w) = eta2, transcribed here and integrated by DOP853, against the generated
    loop `asmdac_kinematic`; and the e1 it gives does not depend on the disturbance."""
    from scipy.integrate import solve_ivp

    from wmrsab.compare.runs import run_comparison
    from wmrsab.scenario import undisturbed

    sc = wmrsab.paper_scenario()
    g, ref = sc.asmdac, sc.reference
    vr, wr = ref.v_ref, ref.w_ref

    def rhs(t, z):
        x, y, th, xr, yr, thr, xi, _, _ = z
        c, s_ = math.cos(th), math.sin(th)
        e1 = c * (xr - x) + s_ * (yr - y)
        e2 = -s_ * (xr - x) + c * (yr - y)
        e3 = thr - th
        v = vr * math.cos(e3) + g.k_d * xi
        w = wr + g.k_e * vr * e2 + g.k_f * vr * math.sin(e3)
        xi_dot = -g.Q * xi + (g.P - xi) * max(0.0, e1) - (g.N + xi) * max(0.0, -e1)
        return [v * c, v * s_, w, vr * math.cos(thr), vr * math.sin(thr), wr, xi_dot, e1**2 + e2**2, e3**2]

    z0 = [*sc.initial.q, *ref.q0, 0.0, 0.0, 0.0]
    sol = solve_ivp(rhs, (0.0, 100.0), z0, method="DOP853", rtol=1e-10, atol=1e-12)
    r = run_comparison("asmdac_kinematic", sc)
    assert r.indices["e1"] == pytest.approx(sol.y[7, -1] / 100.0, rel=1e-6)
    assert r.indices["e2"] == pytest.approx(sol.y[8, -1] / 100.0, rel=1e-6)
    assert r.indices["e3"] is None and r.indices["e4"] is None
    calm = run_comparison("asmdac_kinematic", undisturbed(sc))
    assert calm.indices["e1"] == r.indices["e1"]


def test_the_kinematic_floor_explains_asmdac_s_e1_and_finds_the_k_d_of_the_print():
    from wmrsab.report import paper_check as PC

    k = PC.kinematic_asmdac(wmrsab.paper_scenario())
    assert k["e1"] / k["printed_e1"] == pytest.approx(1.35, abs=0.01)
    assert 0.45 < k["k_d_for_printed"] < 0.55
    from wmrsab.compare.runs import run_comparison

    matched = wmrsab.with_changes(wmrsab.paper_scenario(), {"asmdac": {"k_d": k["k_d_for_printed"]}})
    assert run_comparison("asmdac_kinematic", matched).indices["e1"] == pytest.approx(k["printed_e1"], rel=1e-4)


def test_a_printed_81_run_that_does_not_converge_says_so(tmp_path):
    from wmrsab.compare.runs import Comparison

    r = wmrsab.simulate(wmrsab.paper_scenario(simulation={"T": 5.0}))
    c = Comparison(r, r, r, r, r, {"ASMDAC": {}, "ASGRC": {}, "ASMDAC (81) as printed": {"e1": 0.01, "e2": 1.65}})
    assert c.printed_81_verdict().startswith("does not converge: with the step halved its indices change by up to 165%")
    c.halving["ASMDAC (81) as printed"] = {"e1": 1e-5}
    assert c.printed_81_verdict().startswith("e1 = ")


def test_the_comparison_figure_has_no_empty_panel_and_names_each_quantity(drawn, tmp_path):
    from wmrsab.compare.runs import run_comparison

    sc = wmrsab.paper_scenario(simulation={"T": 10.0})
    plots.comparison_figure(wmrsab.simulate(sc), run_comparison("asmdac", sc), "ASMDAC",
                            ("e_p1", "e_p2", "e_p3"), tmp_path / "f.png", "t")  # fmt: skip
    axes = drawn["f.png"].axes
    assert all(ax.get_lines() for ax in axes)  # no empty grid slot
    labels = {ax.get_ylabel() for ax in axes}
    assert {"ė_1 (m/s)", "ė_2 (rad/s)", "e_p3 (rad)", "proposed: U (V)"} <= labels
    assert all(ax.get_legend() is not None for ax in axes)  # the ė panels had none
    # the torque panel is scaled to the torques (about 5 N m), not to the 130 N m stall torque
    torque = next(ax for ax in axes if ax.get_ylabel() == "ASMDAC: wheel torque (N m)")
    peak = max(np.nanmax(np.abs(line.get_ydata())) for line in torque.get_lines() if len(line.get_ydata()))
    assert torque.get_ylim()[1] < 2 * peak
    assert any("off the axis" in lab for lab in _labels(torque))


def test_the_eps_figure_draws_what_45_bounds_against_rho(drawn, tmp_path):
    from wmrsab.report import paper_check as PC

    r = wmrsab.simulate(wmrsab.paper_scenario(simulation={"T": 20.0}))
    PC.approximation_figure(r, tmp_path / "eps.png")
    for i, ax in enumerate(drawn["eps.png"].axes, start=1):
        labels = _labels(ax)
        assert labels[0].startswith("|eps|, ideal Theta") and labels[-1] == f"rho_{i} = {r.scenario.gains.rho[i - 1]:g}"
        eps, diff = (line.get_ydata() for line in ax.get_lines()[:2])
        assert not np.allclose(eps, diff)  # the bounded quantity is not |H - Ĥ|
    plots.figures(r, tmp_path / "f")
    assert "H_1 - Ĥ_1 (V)" in {ax.get_ylabel() for ax in drawn["H_vs_estimate.png"].axes}
    # the legend typeset, not the raw 'Θ̂_i^T Y_i'
    legend = _labels(drawn["H_vs_estimate.png"].axes[0])
    assert legend == [r"true $H_1 = U_1 - \ddot h_1$", r"estimate $\hat H_1 = \hat\Theta_1^T Y_1$"]


class _SlipRun:
    status = "ok"

    def __init__(self):
        self.t = np.linspace(0.0, 100.0, 2001)
        self.slip = np.where(self.t < 0.2, 5.84, 0.01 + 0.002 * np.sin(self.t))  # a start-up spike, then rolling

    def __getitem__(self, name):
        return {"slip_ratio": self.slip}[name]


def test_the_slip_figure_s_legend_leaves_the_flag_line_visible_and_the_report_says_a_ratio(drawn, tmp_path):
    from wmrsab.report import mujoco as report_mujoco

    plots.slip_figure(_SlipRun(), tmp_path / "slip.png")
    fig = drawn["slip.png"]
    fig.canvas.draw()
    ax = fig.axes[0]
    box = ax.get_legend().get_window_extent()
    flag = next(line for line in ax.get_lines() if line.get_label().startswith("ratio 0.1"))
    y = ax.transData.transform((50.0, flag.get_ydata()[0]))[1]
    assert not (box.y0 <= y <= box.y1), "the legend covers the 0.1 line"
    source = Path(report_mujoco.__file__).read_text()
    assert "(> 10 %)" not in source and "(above {SLIP_FLAG:g})" in source


def test_the_disturbance_study_figure_has_one_legend_and_units(monkeypatch, tmp_path):
    from wmrsab.report import paper_check as PC

    kept = {}
    monkeypatch.setattr(PC, "_save_laid_out", lambda fig, path: kept.setdefault("fig", fig) and path)
    rows = [
        {"s": s, "table": tab, "controller": ctrl, "e1": 1 + s, "e2": 1.0, "e3": 1e-5 * (1 + 100 * s), "e4": 1e-4}
        for s in PC.SCALES
        for tab, ctrls in PC.PRINTED.items()
        for ctrl in ctrls
    ]
    PC.study_figure(rows, tmp_path / "d.png")
    fig = kept["fig"]
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [
        "proposed at s = 0", "proposed (runs)", "proposed printed", "ASMDAC at s = 0", "ASMDAC (runs)",
        "ASMDAC printed", "ASGRC at s = 0", "ASGRC (runs)", "ASGRC printed",
    ]  # fmt: skip
    assert all("(" in ax.get_ylabel() for ax in fig.axes)  # every index with its unit
    # s = 0 is a level, not a point placed at a made-up s on the log axis (it was drawn at 3e-4)
    for ax in fig.axes:
        xs = [x for line in ax.get_lines() if line.get_label().endswith("(runs)") for x in line.get_xdata()]
        assert min(xs) == min(s for s in PC.SCALES if s > 0)
        assert any(line.get_label().endswith("at s = 0") and line.get_linestyle() == ":" for line in ax.get_lines())
    # a span under a decade on a linear axis, the e3 span of three decades on a log one
    assert fig.axes[0].get_yscale() == "linear" and fig.axes[2].get_yscale() == "log"


def test_the_heat_map_index_comes_from_the_spec_and_marks_U_max(drawn, tmp_path):
    from wmrsab.errors import ScenarioError as SpecError
    from wmrsab.sweep import execute
    from wmrsab.sweep import plots as sweep_plots
    from wmrsab.sweep.spec import from_dict

    table = {
        "base": {"simulation": {"T": 5.0}, "initial": {"q": [4.0, -3.0, math.pi / 2]}},  # asks for ~200 V
        "grid": {"gains.ka": [0.05, 0.1], "gains.kb": [5.0, 7.0]},
        "plots": {"index": "e3"},
    }
    spec = from_dict(table, "test heat map")
    frame = execute(spec, tmp_path / "s", workers=1)
    files = sweep_plots.figures(spec, frame, tmp_path / "s")
    assert [f.name for f in files] == ["heatmap_e3.png"]
    ax = drawn["heatmap_e3.png"].axes[0]
    assert all(t.get_text().endswith("*") for t in ax.texts) and "more than U_max" in ax.get_title()
    with pytest.raises(SpecError, match=r"\[plots\]: index must be one of e1, e2, e3, e4, got 'e9'"):
        from_dict({**table, "plots": {"index": "e9"}}, "test heat map")


def test_a_blow_up_to_1e300_volts_is_labelled_by_a_few_decades(drawn, tmp_path):
    """The symlog voltage axis of a run that asks 1e300 V: every other decade up to it was labelled
    (300 labels and their minor ticks a panel, 25 s a figure); now at most about five a side."""
    from wmrsab.report.output import write_run

    r = wmrsab.simulate(wmrsab.paper_scenario(gains={"k3": 1e300}, controller={"period": 0.01}, simulation={"T": 1.0}))
    assert r.status == "diverged"
    write_run(r, tmp_path / "o")
    for ax in drawn["fig7_voltages.png"].axes[:2]:
        assert ax.get_yscale() == "symlog"
        ticks = ax.get_yticks()
        assert 5 <= len(ticks) <= 15 and max(ticks) >= 1e299 and not len(ax.yaxis.get_minorticklocs())


def test_mujoco_slip_has_one_definition_and_a_diverged_run_is_flagged_on_every_figure(drawn, tmp_path):
    pytest.importorskip("mujoco")
    from wmrsab.mujoco.sim import run
    from wmrsab.report.output import write_run

    # the far start that slips and diverges at about 2.7 s
    r = run(wmrsab.paper_scenario(ic=(4.0, -3.0, math.pi / 2), simulation={"T": 5.0}))
    assert r.status == "diverged"
    assert r.extra["max_slip_ratio"] == float(np.max(r["slip_ratio"]))  # the series' own maximum
    t_div = r.extra["t_diverged"]
    assert f"{t_div:.4g} s" in r.message
    write_run(r, tmp_path / "o")
    volts = drawn["fig7_voltages.png"].axes
    assert f"DIVERGED at t = {t_div:.4g} s" in volts[0].get_title()
    assert all(ax.get_yscale() == "symlog" for ax in volts[:2])  # the blow-up and ±U_max both readable
    slip = drawn["slip.png"].axes[0]
    assert "slip ratio" in _labels(slip) and "ratio 0.1 (flagged in the report)" in _labels(slip)
    assert slip.get_yscale() == "log"
    (label,) = [lab for lab in _labels(drawn["fig4_path.png"].axes[0]) if "DIVERGED" in lab]
    assert label.endswith(f"DIVERGED at t = {t_div:.4g} s")


def test_a_diverged_path_does_not_stretch_the_axes_of_the_others(drawn, tmp_path):
    ok = wmrsab.simulate(wmrsab.paper_scenario(simulation={"T": 20.0}))
    bad = wmrsab.simulate(wmrsab.paper_scenario(simulation={"T": 20.0}))
    bad.status = wmrsab.result.Status.DIVERGED
    bad.columns["x"] = bad["x"] + np.linspace(0.0, 500.0, len(bad.t))  # runs far away
    plots.path_xy([ok, bad], ["ok", "far"], tmp_path / "p.png", "two starts")
    ax = drawn["p.png"].axes[0]
    assert ax.get_xlim()[1] < 10 and ax.get_title().count("two starts") == 1


def test_a_lane_change_is_drawn_on_axes_that_show_it_with_its_samples(drawn, tmp_path):
    root = plots.Path(__file__).resolve().parent.parent
    sc = wmrsab.load(root / "examples" / "logged-path.toml")
    plots.paper_figures(wmrsab.simulate(sc), tmp_path)
    ax = drawn["fig4_path.png"].axes[0]
    assert ax.get_aspect() == "auto" and any(t.get_text() == "axes not to scale" for t in ax.texts)
    assert [lab for lab in _labels(ax) if lab.startswith("file samples")]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert (y1 - y0) < 0.25 * (x1 - x0)  # the weave fills the height instead of a 30 m square


def test_distributions_have_units_and_mark_runs_above_U_max(drawn, tmp_path):
    import pandas as pd

    from wmrsab.sweep import plots as sweep_plots

    frame = pd.DataFrame(
        {"e1": [1.0, 2.0, 3.0], "e2": [1.0, 1.1, 1.2], "e3": [1e-5, 2e-5, 3e-5], "e4": [1e-4, 1e-4, 2e-4],
         "exceeds_U_max": [False, True, False]}
    )  # fmt: skip
    sweep_plots.distributions(frame, tmp_path / "d.png", ("grid",))
    fig = drawn["d.png"]
    assert [ax.get_xlabel() for ax in fig.axes] == ["e1 (m²)", "e2 (rad²)", "e3 (m² + rad²)", "e4 ((m² + rad²)/s²)"]
    assert "grid points" in fig._suptitle.get_text() and "Monte Carlo" not in fig._suptitle.get_text()
    assert "runs asking for more than U_max" in _labels(fig.axes[0])
    assert not fig.axes[2].xaxis.get_major_formatter().get_useOffset()


def test_every_command_s_help_lists_exit_codes_and_an_example():
    for command in ("simulate", "reproduce", "compare", "sweep", "tune", "plot"):
        proc = _cli(command, "--help")
        assert proc.returncode == 0
        assert "exit codes:" in proc.stdout and "example:" in proc.stdout and "  2    bad input" in proc.stdout, command
    assert "Lagrangian" in _cli("reproduce", "--help").stdout  # what --variant does


@pytest.mark.smoke
def test_a_sampled_run_s_figures_say_the_control_period(drawn, tmp_path):
    """The figures of a sampled run are not mistaken for the continuous law's: every title names
    the period, and only what the controller outputs is drawn (no Lyapunov or H panels)."""
    from wmrsab.report.output import write_run

    r = wmrsab.simulate(wmrsab.paper_scenario(controller={"period": 0.001}, simulation={"T": 10.0}))
    write_run(r, tmp_path / "o")
    assert {"fig4_path.png", "fig7_voltages.png"} <= set(drawn) and "lyapunov.png" not in drawn
    for name, fig in drawn.items():
        title = fig._suptitle.get_text() if fig._suptitle else fig.axes[0].get_title()
        assert "controller every 1 ms" in title, (name, title)


def test_the_sampling_figure_draws_small_indices_on_log_axes_and_each_series_divergence_apart(drawn, tmp_path):
    """e3, e4 span decades across the periods: on a linear axis they were squashed to 0; the two
    series' 'diverged' marks sat on one another."""
    import pandas as pd

    from wmrsab.report import sampling

    starts = [[-2.0, 5.0, 1.0], [1.0, 1.0, 0.0]]
    periods = [1e-4, 1e-3, 1e-2, 5e-2]

    def rows(diverged_at):
        out = []
        for p in periods:
            for q in starts:
                ok = p < diverged_at
                out.append({"controller.period": p, "initial.q[0]": q[0], "initial.q[1]": q[1], "initial.q[2]": q[2],
                            "status": "ok" if ok else "diverged", "e1": 2.0 + p, "e2": 1.0, "e3": 1e-4 * (1 + 1e4 * p),
                            "e4": 1e-3 * (1 + 1e4 * p), "peak_abs_U": 30.0, "chatter_rms": 0.01 + p,
                            "settling_time": 50.0 if ok else math.nan})  # fmt: skip
        return pd.DataFrame(out)

    s = {
        "rows": {"exact states": rows(5e-2), "encoders and pose noise": rows(1e-2)},
        "continuous": {0: {"e1": 2.0, "e2": 1.0, "e3": 1e-4, "e4": 1e-3}},
        "starts": starts,
    }
    sampling.figure(s, tmp_path / "sampling.png", 40.0)
    axes = drawn["sampling.png"].axes
    by_label = {ax.get_ylabel(): ax for ax in axes}
    assert by_label["e3 (79)"].get_yscale() == "log" and by_label["e4 (80)"].get_yscale() == "log"
    assert by_label["e2 (78)"].get_yscale() == "linear"  # a constant: nothing to spread
    e1 = by_label["e1 (77)"]
    marks = {line.get_label(): line for line in e1.get_lines() if line.get_label().startswith("diverged")}
    assert set(marks) == {"diverged: exact states", "diverged: encoders and pose noise"}
    heights = {float(line.get_ydata()[0]) for line in marks.values()}
    assert len(heights) == 2  # one row each, not drawn over one another


def test_a_sampled_run_s_zoom_draws_every_update_and_they_are_the_run_s_own(drawn, tmp_path):
    """The 'first 5 s' column of a sampled run drew the 0.05 s output samples: the 1 kHz held steps and
    the sensor noise were aliased. It now draws a re-run of those 5 s sampled at every update, whose
    values at the output sample times are the run's own, exactly (the loop is deterministic)."""
    sc = wmrsab.with_changes(wmrsab.scenario.load(ROOT / "examples" / "sampled-1khz.toml"), {"simulation": {"T": 12.0}})
    r = wmrsab.simulate(sc)
    plots.figures(r, tmp_path)
    zoom = drawn["fig7_voltages.png"].axes[1]
    assert "every update, T_c = 1 ms" in zoom.get_title()
    (line,) = zoom.get_lines()[:1]
    t, u = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
    assert len(t) == 5001 and line.get_drawstyle() == "steps-post"
    at_samples = np.isin(np.round(t, 9), np.round(r.t, 9))
    np.testing.assert_array_equal(u[at_samples], r["U1"][r.t <= 5.0])
    loaded = wmrsab.Result.load(_saved(r, tmp_path / "folder"))  # no plan: the output samples, said so
    drawn.clear()
    plots.figures(loaded, tmp_path / "again")
    assert "output samples every 50 ms" in drawn["fig7_voltages.png"].axes[1].get_title()


def _saved(r, folder):
    r.save(folder)
    return folder
