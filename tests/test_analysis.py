"""wmrsab.analysis (issue 36): the linearised sampled loop is the compiled loop's slope, its period
bound separates settling from growth, and what it cannot describe is refused in one line."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

import wmrsab
from wmrsab.analysis import linear_scenario, linearise, settled_plan
from wmrsab.errors import ScenarioError
from wmrsab.sampled import simulate_sampled

ROOT = Path(__file__).resolve().parent.parent


@cache
def _paper():
    return linearise(wmrsab.paper_scenario())


@cache
def _line():
    return linearise(wmrsab.load(ROOT / "examples" / "line.toml"))


def _pose_error(r) -> np.ndarray:
    return np.hypot(np.hypot(r["e_p1"], r["e_p2"]), r["e_p3"])


def test_the_period_map_is_the_slope_of_the_compiled_sampled_loop_over_one_period():
    """Central differences of one period of the compiled loop (ETDRK4 at rtol 1e-10) in seven
    directions against Phi (python-control's hold of the emitted parts): measured within 2e-7."""
    T = 0.02
    sc = wmrsab.paper_scenario(
        reference={"q0": [2.0, 0.0, 0.3]},  # away from the world axes: the Coulomb signs of (70) stay put
        simulation={"switching": "smooth", "friction_sign": "smooth", "rtol": 1e-10, "atol": 1e-12, "T": T,
                    "sample": T, "h_max": T},
    )  # fmt: skip
    lin = linearise(sc)
    Phi = lin.period_map(T)

    def one_period(offset, deviation):
        r = simulate_sampled(settled_plan(lin, offset, period=T, deviation=deviation), "compiled")
        # the run's own columns: e_p and e are the controller's outputs (exact sensing), the rest states
        return tuple(np.array([r[n][row] for n in lin.names]) for row in (0, 1))

    moves = [((1e-5, 0, 0), {}), ((0, 1e-5, 0), {}), ((0, 0, 1e-5), {}), ((0, 0, 0), {"v": 1e-5}),
             ((0, 0, 0), {"i1": 1e-4}), ((0, 0, 0), {"z1_2": 1e-5}), ((0, 0, 0), {"thetahat1_0": 1e-4})]  # fmt: skip
    for offset, dev in moves:
        a0, a1 = one_period(offset, dev)
        b0, b1 = one_period(tuple(-o for o in offset), {k: -v for k, v in dev.items()})
        d0, d1 = (a0 - b0) / 2, (a1 - b1) / 2
        assert np.linalg.norm(d1 - Phi @ d0) < 1e-5 * np.linalg.norm(Phi @ d0), (offset, dev)


@pytest.mark.parametrize("which", ["circle", "line"])
def test_from_1_cm_and_0_01_rad_off_the_loop_settles_at_0_8_bound_and_grows_at_1_25_bound(which):
    lin = _paper() if which == "circle" else _line()
    bound = lin.period_bound()
    assert 0.01 < bound < 1.0
    settles = simulate_sampled(settled_plan(lin, (0.01, 0.0, 0.01), period=0.8 * bound), "compiled")
    grows = simulate_sampled(settled_plan(lin, (0.01, 0.0, 0.01), period=1.25 * bound), "compiled")
    start = _pose_error(settles)[0]
    assert settles.status == "ok" and _pose_error(settles)[-1] < 0.01 * start
    assert grows.status == "diverged" or _pose_error(grows)[-1] > 10 * start, grows.message


@pytest.mark.smoke
def test_the_bound_shrinks_with_delay_and_the_margin_is_where_the_radius_crosses_1():
    lin = _paper()
    b0, b1, b2 = (lin.period_bound(d) for d in (0, 1, 2))
    assert b0 > b1 > b2 > 0
    assert lin.spectral_radius(0.999 * b0) < 1 <= lin.spectral_radius(1.001 * b0)
    T = 0.01
    m = lin.delay_margin(T)
    assert m is not None and m >= 1
    assert lin.spectral_radius(T, m) < 1 <= lin.spectral_radius(T, m + 1)
    assert lin.delay_margin(1.1 * b0) is None


def test_the_module_functions_are_the_linearisation_s():
    from wmrsab.analysis import delay_margin, period_bound

    sc = wmrsab.paper_scenario(controller={"period": 0.01})
    assert period_bound(sc) == _paper().period_bound() and period_bound(sc, 1) == _paper().period_bound(1)
    assert delay_margin(sc) == _paper().delay_margin(0.01)
    with pytest.raises(ScenarioError, match=r"controller\.period"):
        delay_margin(wmrsab.paper_scenario())


@pytest.mark.parametrize("channel", [0, 1])
def test_a_channel_s_delay_margin_is_where_a_delay_in_that_voltage_turns_the_loop_unstable(channel):
    """python-control's margins of the loop broken at one voltage: the continuous loop with that
    voltage delayed (an 8th-order Pade approximant) is stable at 0.9 x the delay margin, not at 1.1 x."""
    import control as ct

    lin = _paper()
    L = lin.broken_at(channel)
    closed = ct.feedback(L, 1)  # closing the broken loop gives the loop itself
    assert np.allclose(np.sort_complex(closed.poles()), np.sort_complex(np.linalg.eigvals(lin.A)), rtol=1e-6)
    tau = lin.channel_margins()[channel]["delay_margin"]
    assert 0.001 < tau < 1.0
    for factor, stable in ((0.9, True), (1.1, False)):
        num, den = ct.pade(factor * tau, 8)
        delayed = ct.feedback(L * ct.tf(num, den), 1)
        assert (max(delayed.poles().real) < 0) == stable, factor


def test_at_settled_takes_the_higher_coefficients_where_the_continuous_run_leaves_them():
    sc = wmrsab.paper_scenario()
    settled = linearise(sc, at="settled")
    final = wmrsab.simulate(settled.scenario)  # the linearised scenario: no disturbance
    eq = settled.equilibrium
    for name in ("thetahat1_1", "thetahat1_4", "thetahat2_7"):  # orders 1, 1, 1: entries 1, 4 and 7 in use
        assert eq[name] == pytest.approx(final[name][-1]) and eq[name] != 0
    assert eq["thetahat1_2"] == 0  # a masked entry never moves
    assert eq["thetahat1_0"] == _paper().equilibrium["thetahat1_0"]  # the constant term is the steady voltage
    assert 0.8 < settled.period_bound() / _paper().period_bound() < 1.0  # the slope in z moves the bound a little
    with pytest.raises(ScenarioError, match="at: "):
        linearise(sc, at="end")


def test_the_modes_are_named_slowest_the_posture_fastest_the_currents():
    lin = _paper()
    slow, fast = lin.modes[0], lin.modes[-1]
    assert all(m.eigenvalue.real < 0 for m in lin.modes) and len(lin.modes) == len(lin.names)
    assert {n for n, _ in slow.states} <= {"e_p1", "e_p2", "e_p3"}
    assert {n for n, _ in fast.states} <= {"i1", "i2"} and fast.time_constant < 0.001
    assert not set(lin.names) & {"thetahat1_1", "thetahat2_3"}  # the continuum left out


def test_the_equilibrium_is_the_steady_motion_and_the_law_holds_the_steady_voltage():
    eq = _paper().equilibrium
    assert eq["v"] == pytest.approx(0.2) and eq["w"] == pytest.approx(0.1)
    assert all(eq[n] == 0 for n in ("e_p1", "e_p2", "e_p3", "e1", "e2", "z1_1", "z1_2"))
    assert 0 < eq["thetahat1_0"] < eq["thetahat2_0"]  # the right (outer) wheel runs faster on the left turn


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"reference": {"shape": "lemniscate"}}, "reference.shape"),
        ({"simulation": {"variant": "printed"}}, "simulation.variant"),
        ({"gains": {"e0": [0.1, 0.0]}}, "gains.e0"),
    ],
)
def test_what_the_linearisation_does_not_describe_is_refused_naming_the_field(changes, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        linearise(wmrsab.paper_scenario(**changes))


def test_wmrsab_analyse_prints_the_bound_and_margin_and_draws_the_figure(tmp_path):
    proc = run_cli("analyse", "--scenario", ROOT / "examples" / "sampled-1khz.toml", "--out", tmp_path / "a")
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    bound = _paper().period_bound()
    assert f"{bound * 1e3:.4g} ms" in text and "delay margin" in text and "slowest mode" in text
    assert (tmp_path / "a" / "spectral-radius.png").stat().st_size > 10_000


def test_a_steady_voltage_above_U_max_is_said():
    from wmrsab.analysis_view import steady_above_U_max

    said = steady_above_U_max(linearise(wmrsab.paper_scenario(motor={"U_max": 5.0})))
    assert len(said) == 1 and "9.195 V" in said[0] and "U_max = 5 V" in said[0]
    assert not steady_above_U_max(_paper())


def test_wmrsab_analyse_refuses_a_figure_eight_in_one_line(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text('[reference]\nshape = "lemniscate"\n')
    proc = run_cli("analyse", "--scenario", sc, "--out", tmp_path / "a")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"wmrsab: error: {sc}: reference.shape")


@pytest.mark.parametrize(("variant", "invariant"), [("derived", True), ("printed", False)])
def test_the_printed_plant_is_refused_because_its_dynamics_turn_with_the_heading(variant, invariant):
    """The reason the refusal gives, measured: with no disturbance and no Coulomb friction, the
    printed plant's accelerations change when robot and reference turn together; the derived's do not."""
    import casadi as ca

    from wmrsab._runtime.generated import load_model
    from wmrsab.plan import plan

    model = load_model()
    f = ca.Function.load(str(model.root / "casadi" / f"closed_loop_{variant}.casadi"))
    sc = linear_scenario(wmrsab.paper_scenario(robot={"f_c": 0.0}, simulation={"variant": variant}))
    p = plan(sc).p
    names = list(model.state)
    rates = []
    for turn in (0.0, 1.0):
        x = dict.fromkeys(names, 0.0)
        x.update({"v": 0.2, "w": 0.1, "i1": 0.1, "i2": 0.2, "theta": 0.3 + turn, "theta_ref": 0.35 + turn})
        x.update({"h_d2": x["theta"], "x_ref": 0.01 * np.cos(turn), "y_ref": 0.01 * np.sin(turn)})
        out = np.asarray(f(0.0, [x[n] for n in names], p, np.zeros(len(model.reference_data))), float).ravel()
        rates.append(out[[names.index("v"), names.index("w")]])
    assert np.allclose(rates[0], rates[1], rtol=1e-12, atol=1e-12) == invariant
