"""Time-varying references: the circle unchanged, a logged circle, exact derivatives of every
shape, a closed-form line, every back end on the same reference, and one-line input errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from conftest import run_cli

import wmrsab
from wmrsab.compare import run_comparison
from wmrsab.reference import build, speeds, trajectory

ROOT = Path(__file__).resolve().parent.parent
# the paper runs as computed before time-varying references existed (commit 2291de4, T = 100 s)
CIRCLE_BEFORE = {
    (-2.0, 5.0, 7 * math.pi / 4): (
        1.9720392449861486,
        1.4532717507296462,
        0.0006162197096831821,
        0.0007894315445362095,
    ),
    (1.0, -1.0, math.pi / 2): (0.07929566463552647, 0.023380328189934466, 0.0006262563733445806, 0.0012119163530801105),
}
CALM = {"a1": [0.0] * 3, "b1": [0.0] * 3, "a2": 0.0, "b2": 0.0}


def changed_defaults() -> list[str]:
    """The parameter-table defaults that differ from those the golden values were computed with
    (tests/golden_defaults.json): a golden value then says what changed instead of a bare number."""
    import json

    recorded = json.loads((ROOT / "tests" / "golden_defaults.json").read_text())
    now = {f"{e['section']}.{e['key']}": e["default"] for e in wmrsab.scenario.entries() if e["section"]}
    return [
        f"{k}: {recorded.get(k, '(none)')} -> {now.get(k, '(none)')}"
        for k in sorted(set(recorded) | set(now))
        if recorded.get(k) != now.get(k)
    ]


@pytest.mark.parametrize("start", list(CIRCLE_BEFORE))
def test_the_circle_through_the_new_machinery_gives_the_same_indices(start):
    changed = changed_defaults()
    if changed:
        pytest.fail(
            "the golden indices were computed with other defaults; changed since: "
            + "; ".join(changed)
            + " (re-record CIRCLE_BEFORE and tests/golden_defaults.json if the change is meant)"
        )
    r = wmrsab.simulate(wmrsab.paper_scenario(ic=start, simulation={"integrator": "fixed"}))  # as computed then
    for k, before in zip(("e1", "e2", "e3", "e4"), CIRCLE_BEFORE[start]):
        # 1e-9: the physics, not the bits (another compiler or libm moves the last digits)
        assert r.indices[k] == pytest.approx(before, rel=1e-9), k


def test_a_changed_default_is_named_by_the_golden_value_check(monkeypatch):
    original = wmrsab.scenario.entries()
    edited = [{**e, "default": 2.0} if (e["section"], e["key"]) == ("motor", "R_m") else e for e in original]
    monkeypatch.setattr(wmrsab.scenario, "entries", lambda: edited)
    assert changed_defaults() == ["motor.R_m: 1.6 -> 2.0"]


def _circle_csv(path: Path) -> Path:
    t = np.round(np.arange(0.0, 100.0001, 0.1), 10)  # 10 Hz
    th = math.pi / 2 + 0.1 * t
    x, y = 2.0 + 2.0 * (np.sin(th) - 1.0), -2.0 * np.cos(th)
    np.savetxt(path, np.c_[t, x, y], delimiter=",", header="t,x,y", comments="", fmt="%.10g")
    return path


def test_a_logged_circle_at_10_hz_reproduces_the_circle(tmp_path):
    csv = _circle_csv(tmp_path / "circle.csv")
    logged = wmrsab.simulate(wmrsab.paper_scenario(reference={"shape": "file", "path": str(csv)}))
    circle = wmrsab.simulate(wmrsab.paper_scenario())
    for k in circle.indices:
        assert logged.indices[k] == pytest.approx(circle.indices[k], rel=5e-3), k


def _lemniscate_speeds(A, B, W, ts):
    """v, w, v', w' of the figure-eight by SymPy from x(t), y(t), independently of derive/."""
    t = sp.Symbol("t")
    x, y = A * sp.sin(W * t), B * sp.sin(W * t) * sp.cos(W * t)
    v = sp.sqrt(sp.diff(x, t) ** 2 + sp.diff(y, t) ** 2)
    w = sp.diff(sp.atan2(sp.diff(y, t), sp.diff(x, t)), t)
    f = sp.lambdify(t, [v, w, sp.diff(v, t), sp.diff(w, t)], "numpy")
    return np.array([np.broadcast_to(c, ts.shape) for c in f(ts)]).T


def test_figure_eight_speeds_and_their_rates_match_sympy(rng):
    sc = wmrsab.paper_scenario(reference={"shape": "lemniscate", "A": 1.7, "B": 2.3, "Omega": 0.2})
    ts = np.sort(rng.uniform(0, 100, 25))
    np.testing.assert_allclose(speeds(sc, build(sc), ts), _lemniscate_speeds(1.7, 2.3, 0.2, ts), rtol=1e-10, atol=1e-12)


def _fd(f, ts, h):
    """Fourth-order central difference of f at ts."""
    return (f(ts - 2 * h) - 8 * f(ts - h) + 8 * f(ts + h) - f(ts + 2 * h)) / (12 * h)


@pytest.mark.parametrize("shape", ["waypoints", "file"])
def test_spline_rates_are_the_derivatives_of_the_speeds(shape, rng, tmp_path):
    ref_keys = {"shape": shape}
    if shape == "file":
        ref_keys["path"] = str(ROOT / "examples" / "logged-path.csv")
    sc = wmrsab.paper_scenario(reference=ref_keys)
    ref = build(sc)
    ts = np.sort(rng.uniform(1, 99, 20))
    r = speeds(sc, ref, ts)
    h = 1e-3
    for k, (value, rate) in enumerate(((0, 2), (1, 3))):
        fd = _fd(lambda tt, j=value: speeds(sc, ref, tt)[:, j], ts, h)
        np.testing.assert_allclose(r[:, rate], fd, rtol=1e-5, atol=1e-7, err_msg=f"component {k}")
    # the heading the reference robot integrates is the direction of the spline's velocity
    dt = 0.01
    q, _ = trajectory(sc, ref, dt, 10000)
    d = ref.d(dt * np.arange(10001))
    gap = np.angle(np.exp(1j * (q[:, 2] - np.arctan2(d[:, 1], d[:, 0]))))
    assert np.max(np.abs(gap)) < 1e-6
    # and the robot's position follows the spline's: x' from the integrated path
    np.testing.assert_allclose(np.gradient(q[:, 0], dt)[5:-5], d[5:-5, 0], atol=1e-4)


def test_a_line_started_on_it_stays_on_it_in_closed_form():
    sc = wmrsab.paper_scenario(
        reference={"shape": "line", "v_ref": 0.2, "q0": [0.0, 0.0, 0.0]},
        initial={"q": [0.0, 0.0, 0.0]},
        disturbance=CALM,
    )
    r = wmrsab.simulate(sc)
    assert r.status == "ok"
    np.testing.assert_allclose(r["x_ref"], 0.2 * r.t, atol=1e-9)  # x_ref = v_ref t
    assert np.max(np.abs(r["y_ref"])) == 0.0 and np.max(np.abs(r["theta_ref"])) == 0.0
    # the robot starts at rest on the line: it lags along it and never leaves it by more than 2 mm
    assert np.max(np.abs(r["y"])) < 2e-3 and np.max(np.abs(r["theta"])) < 0.02
    late = r.t > 50
    assert np.max(np.abs(r["e_p1"][late])) < 1e-3 and np.max(np.abs(r["e_p2"][late])) < 1e-3


def test_comparison_controllers_track_the_same_reference():
    sc = wmrsab.paper_scenario(reference={"shape": "lemniscate"}, initial={"q": [-0.5, -0.5, 0.0]},
                               simulation={"T": 20.0})  # fmt: skip
    prop = wmrsab.simulate(sc)
    for kind in ("asmdac", "asgrc"):
        other = run_comparison(kind, sc)
        assert other.status == "ok"
        np.testing.assert_allclose(other.q_ref, prop.q_ref, atol=1e-7)


def test_mujoco_controller_follows_the_scenarios_reference():
    pytest.importorskip("mujoco")
    from wmrsab.mujoco.sim import run

    sc = wmrsab.paper_scenario(reference={"shape": "lemniscate"}, initial={"q": [-0.5, -0.5, 0.0]},
                               simulation={"T": 4.0})  # fmt: skip
    mj, an = run(sc), wmrsab.simulate(sc)
    n = min(len(mj.t), len(an.t))
    np.testing.assert_allclose(mj.q_ref[:n], an.q_ref[:n], atol=1e-6)


def _cli(*args, cwd=ROOT):
    return run_cli(*args, cwd=cwd)


BAD_CSV = {
    "missing": (None, "no such file"),
    "header": ("time,x,y\n0,0,0\n", "header t,x,y"),
    "order": ("t,x,y\n" + "".join(f"{t},{0.2 * t},0\n" for t in (0, 1, 2, 2, 3, 4, 5, 200)), "row 5"),
    "non_finite": ("t,x,y\n" + "".join(f"{t},{0.2 * t},0\n" for t in range(6)) + "6,nan,0\n", "row 8"),
    "few_rows": ("t,x,y\n0,0,0\n1,0.2,0\n200,40,0\n", "at least 6 rows"),
    "short": ("t,x,y\n" + "".join(f"{t},{0.2 * t},0\n" for t in range(10)), "cover t = 0..9 s"),
    "stops": ("t,x,y\n" + "".join(f"{t},{min(t, 50) * 0.2},0\n" for t in range(0, 101, 2)), "v_ref drops"),
}


@pytest.mark.parametrize("case", sorted(BAD_CSV))
def test_a_bad_trajectory_file_is_one_line_and_exit_2(case, tmp_path):
    text, needle = BAD_CSV[case]
    csv = tmp_path / "path.csv"
    if text is not None:
        csv.write_text(text)
    scenario = tmp_path / "s.toml"
    scenario.write_text('[reference]\nshape = "file"\npath = "path.csv"\n')
    proc = _cli("simulate", "--scenario", str(scenario), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert needle in line and "reference.path" in line and str(scenario) in line and str(csv) in line, line


BAD_REFERENCE = {
    "zero_speed": ('shape = "circle"\nv_ref = 0.0\n', "reference.v_ref"),
    "two_points": ('shape = "waypoints"\npoints = [[0, 0], [1, 0]]\n', "reference.points"),
    "coincident": ('shape = "waypoints"\npoints = [[0, 0], [1, 0], [1, 0], [0, 1]]\n', "reference.points"),
    "open_too_short": ('shape = "waypoints"\nclosed = false\n', "reference.points"),
    "key_of_other_shape": ('shape = "line"\nw_ref = 0.3\n', "reference.w_ref"),
    "bad_shape": ('shape = "spiral"\n', "reference.shape"),
    "bad_points": ('shape = "waypoints"\npoints = [1, 2, 3]\n', "reference.points"),
}


@pytest.mark.parametrize("case", sorted(BAD_REFERENCE))
def test_a_bad_reference_is_one_line_and_exit_2(case, tmp_path):
    text, field = BAD_REFERENCE[case]
    scenario = tmp_path / "s.toml"
    scenario.write_text("[reference]\n" + text)
    proc = _cli("simulate", "--scenario", str(scenario), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert field in line and str(scenario) in line, line


def test_the_figure_eight_example_runs_and_records_its_feasibility(tmp_path):
    import json

    proc = _cli("simulate", "--scenario", "examples/figure-eight.toml", "--out", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "out" / "indices.json").read_text())
    feas = summary["reference"]["feasibility"]
    assert summary["reference"]["shape"] == "lemniscate"
    assert feas["peak_v_ref"] == pytest.approx(0.125 * math.hypot(2.0, 2.0), rel=1e-3)  # Omega sqrt(A^2 + B^2)
    assert 0 < feas["peak_abs_U_needed"] < feas["U_max"] and summary["indices"]["e1"] < 0.1


def test_an_infeasible_reference_is_a_one_line_warning(tmp_path):
    scenario = tmp_path / "fast.toml"
    scenario.write_text('[reference]\nshape = "lemniscate"\nOmega = 1.5\n[simulation]\nT = 2.0\n')
    proc = _cli("simulate", "--scenario", str(scenario), "--out", str(tmp_path / "out"))
    warnings = [ln for ln in proc.stderr.splitlines() if "warning" in ln and "no-slip" not in ln]
    # one line for the reference's own demand, one for what the law then asked (and one for traction)
    assert len(warnings) == 2 and all("U_max = 40 V" in w for w in warnings), proc.stderr
    assert "the reference alone needs" in warnings[0] and "the law asks for up to" in warnings[1]


def test_a_sweep_varies_a_shape_parameter(tmp_path):
    from wmrsab.sweep import execute
    from wmrsab.sweep.spec import from_dict

    spec = from_dict(
        {
            "base": {"reference": {"shape": "lemniscate"}, "simulation": {"T": 5.0}},
            "grid": {"reference.Omega": [0.1, 0.2]},
        },
        "spec",
    )
    rows = execute(spec, tmp_path / "sweep", workers=1)
    assert sorted(rows["reference.Omega"]) == [0.1, 0.2] and rows["e1"].nunique() == 2


@pytest.mark.parametrize("shape", ["circle", "line", "lemniscate", "waypoints", "file"])
@pytest.mark.smoke
def test_the_reference_generator_is_the_reference_robot_of_every_shape(shape):
    """q_ref(t_k) as the controller computes it (reference_posture: closed forms, or the spline's
    position pieces) against the reference robot (10) integrated by RK4 at 10 ms; and the spline's
    position pieces are the integral of its derivative pieces."""
    from wmrsab._runtime.controller import ReferenceGenerator
    from wmrsab.parameters import parameter_vector

    keys = {"shape": shape}
    if shape == "file":
        keys["path"] = str(ROOT / "examples" / "logged-path.csv")
    if shape == "lemniscate":
        keys.update(A=2.0, B=2.0, Omega=0.125)
    sc = wmrsab.paper_scenario(reference=keys)
    ref = build(sc)
    dt, n = 0.01, 10_000
    q, _ = trajectory(sc, ref, dt, n)
    gen = ReferenceGenerator(parameter_vector(sc), ref)
    ts = dt * np.arange(n + 1)
    g = gen.along(ts)
    np.testing.assert_allclose(g[:, :2], q[:, :2], atol=1e-6)
    np.testing.assert_allclose(g[:, 2], q[:, 2], atol=1e-6)  # unwrapped as the integrated heading
    np.testing.assert_allclose(g[0], np.array(ref.q0), rtol=0, atol=1e-15)  # atan2 of the spline: one ulp
    if ref.n_pieces:
        pos = ref.position(ts)
        np.testing.assert_allclose(np.gradient(pos[:, 0], dt)[5:-5], ref.d(ts)[5:-5, 0], atol=1e-4)


def test_the_reference_generator_without_a_compiler_is_the_compiled_one(monkeypatch):
    from wmrsab._runtime import controller as C
    from wmrsab.errors import CompilerUnavailable
    from wmrsab.parameters import parameter_vector

    sc = wmrsab.paper_scenario(reference={"shape": "waypoints"})
    ref = build(sc)
    ts = np.linspace(0.0, 100.0, 301)
    compiled = C.ReferenceGenerator(parameter_vector(sc), ref).along(ts)

    def no_compiler():
        raise CompilerUnavailable("no C compiler found")

    monkeypatch.setattr(C, "_library", no_compiler)
    vm = C.ReferenceGenerator(parameter_vector(sc), ref).along(ts)
    np.testing.assert_allclose(vm, compiled, rtol=0, atol=1e-12)


def test_reference_data_refuses_pieces_without_their_position():
    """The driver reads the position pieces by the derivative pieces' count: a table short of them
    is refused before it reaches C."""
    from wmrsab.reference import ND, PP_ORDER, ReferenceData

    with pytest.raises(ValueError, match="position pieces"):
        ReferenceData("file", (0.0, 0.0, 0.0), np.arange(3.0), np.zeros((2, ND, PP_ORDER)))
    with pytest.raises(ValueError, match="breaks"):
        ReferenceData("file", (0.0, 0.0, 0.0), np.arange(2.0), np.zeros((2, ND, PP_ORDER)))
