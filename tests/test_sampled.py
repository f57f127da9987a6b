"""The controller as a robot runs it ([controller] period, delay): the sampled loop converges to
the continuous one at the order of its discretisation, refuses what it cannot run, and every back
end honours the keys or refuses them in one line."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from conftest import run_cli

import wmrsab

INDICES = ("e1", "e2", "e3", "e4")


@cache
def _continuous() -> dict[str, float]:
    return wmrsab.simulate(wmrsab.paper_scenario()).indices


def _sampled(period: float, **controller) -> wmrsab.Result:
    return wmrsab.simulate(wmrsab.paper_scenario(controller={"period": period, **controller}))


def _rel(a: dict, b: dict) -> dict[str, float]:
    return {k: abs(a[k] - b[k]) / abs(b[k]) for k in INDICES}


def test_a_period_of_0_1_ms_gives_the_continuous_indices_within_0_5_percent():
    r = _sampled(1e-4)
    assert r.status == "ok" and r.extra["control_period"] == 1e-4 and r.extra["updates"] == 1_000_000
    worst = max(_rel(r.indices, _continuous()).values())
    assert worst < 5e-3, worst  # measured 3.1e-4 (e3, e4 move most)


def test_the_sampled_loop_converges_at_order_one_as_forward_euler_and_the_hold_are():
    periods = (2.5e-3, 1.25e-3, 6.25e-4)
    errors = np.array([[_rel(_sampled(T_c).indices, _continuous())[k] for k in INDICES] for T_c in periods])
    orders = np.diff(np.log(errors), axis=0) / np.diff(np.log(periods))[:, None]
    assert np.all((orders > 0.9) & (orders < 1.1)), orders  # measured 0.99-1.01


def test_period_0_is_the_continuous_loop():
    sc = wmrsab.paper_scenario(controller={"period": 0.0}, simulation={"T": 10.0})
    r, ref = wmrsab.simulate(sc), wmrsab.simulate(wmrsab.paper_scenario(simulation={"T": 10.0}))
    assert r.indices == ref.indices and "V_k" in r.columns and "h1_odo" not in r.columns


@pytest.mark.smoke
def test_a_one_period_delay_runs_differs_and_vanishes_as_the_period_does():
    plain, late = _sampled(1e-2), _sampled(1e-2, delay=1)
    assert plain.status == late.status == "ok"
    assert max(_rel(late.indices, plain.indices).values()) > 1e-3  # the delay changes the run
    assert max(_rel(_sampled(1e-4, delay=1).indices, _continuous()).values()) < 5e-3


def test_the_series_hold_the_controller_state_and_outputs_with_units():
    r = _sampled(1e-3)
    for name in ("h_d1", "z1_1", "thetahat1_0", "h1_odo", "U1", "U1_raw", "e_p1", "edot2", "x_ref", "i1"):
        assert name in r.columns, name
    # the controller's arc is the Euler integral of the measured v: within v T_c / 2 per update of the true h1
    assert np.max(np.abs(r["h1_odo"] - r["h1"])) < 0.2 * 1e-3 * 100
    assert not math.isnan(r.indices["e2_wrapped"])


def test_a_period_that_does_not_divide_the_sample_samples_every_nearest_whole_number_of_periods():
    """The report's fine period grid needs periods such as 3 ms beside the 50 ms sample."""
    sc = wmrsab.paper_scenario(controller={"period": 0.003}, simulation={"T": 1.0})
    r = wmrsab.simulate(sc)
    assert r.status == "ok" and r.extra["output_sample"] == pytest.approx(0.051)  # 17 periods
    assert np.allclose(np.diff(r.t), 0.051) and r.t[-1] <= 1.0 and r.extra["updates"] == 333


BAD = {
    "above_T": (
        "[controller]\nperiod = 2.0\n[simulation]\nT = 1.0\nsample = 1.0\nh_max = 0.025\n",
        "controller.period",
        "simulation.T",
    ),
    "negative": ("[controller]\nperiod = -0.001\n", "controller.period", ">= 0"),
    "delay_2": ("[controller]\nperiod = 0.001\ndelay = 2\n", "controller.delay", "<= 1"),
    "fixed": ('[controller]\nperiod = 0.001\n[simulation]\nintegrator = "fixed"\n', "controller.period", "fixed"),
    "too_many_updates": ("[controller]\nperiod = 1e-6\n", "controller.period", "--allow-large"),
    "negative_noise": ("[controller]\nperiod = 0.001\nnoise_speed = [-0.1, 0.0]\n", "controller.noise_speed", ">= 0"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_controller_keys_are_one_line_and_exit_2(tmp_path, case):
    text, key, needle = BAD[case]
    f = tmp_path / "s.toml"
    f.write_text(text)
    proc = run_cli("simulate", "--scenario", f, "--out", tmp_path / "o")
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert key in line and needle in line, line


def test_compare_refuses_a_period_in_one_line(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[controller]\nperiod = 0.001\n")
    proc = run_cli("compare", "--scenario", f, "--json")
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert "controller.period" in line and "continuous" in line


def test_the_mujoco_plant_runs_at_the_scenario_s_period_and_refuses_one_it_cannot_step():
    pytest.importorskip("mujoco")
    from wmrsab.errors import ScenarioError
    from wmrsab.mujoco.sim import run

    r = run(wmrsab.paper_scenario(controller={"period": 0.005}, simulation={"T": 2.0}))
    assert r.status == "ok" and r.extra["control_period"] == 0.005
    late = run(wmrsab.paper_scenario(controller={"period": 0.005, "delay": 1}, simulation={"T": 2.0}))
    assert late.indices["e1"] != r.indices["e1"]
    with pytest.raises(ScenarioError, match=r"controller.period.*multiple"):
        run(wmrsab.paper_scenario(controller={"period": 0.0025}, simulation={"T": 2.0}))


def test_simulate_writes_a_sampled_run_and_plot_redraws_it(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[controller]\nperiod = 0.001\n[simulation]\nT = 10.0\n")
    proc = run_cli("simulate", "--scenario", f, "--out", tmp_path / "o")
    assert proc.returncode == 0, proc.stderr
    import json

    docs = json.loads((tmp_path / "o" / "columns.json").read_text())
    assert "h1_odo" in docs and docs["h1_odo"]["unit"] == "m"
    back = wmrsab.Result.load(tmp_path / "o")
    assert back.indices == pytest.approx(wmrsab.simulate(wmrsab.load(f)).indices, rel=1e-12)
    assert run_cli("plot", tmp_path / "o").returncode == 0


def test_a_sweep_varies_the_period(tmp_path):
    from wmrsab.sweep import execute
    from wmrsab.sweep.spec import from_dict

    spec = from_dict({"base": {"simulation": {"T": 5.0}}, "grid": {"controller.period": [0.0, 0.01, 0.001]}}, "s")
    rows = execute(spec, tmp_path / "sw", workers=1)
    assert list(rows.sort_values("controller.period")["status"]) == ["ok"] * 3
    assert rows["mean_e1" if "mean_e1" in rows else "e1"].nunique() == 3


# --- the sensor model (driver.c sensor_measure): encoders, an odometry pose, seeded noise


def test_fine_encoders_and_exact_odometry_converge_to_the_exact_states():
    """At 0.1 ms: 1e9 counts per revolution (a speed quantum of 6e-5 rad/s) and dead reckoning from
    exact wheel speeds stay within 0.5 % of the continuous loop (measured 4.1e-4 and 3.2e-4)."""
    for controller in ({"counts": 10**9}, {"pose": "odometry"}):
        r = _sampled(1e-4, **controller)
        assert r.status == "ok" and max(_rel(r.indices, _continuous()).values()) < 5e-3, controller


def test_coarse_encoders_are_felt_and_the_noise_is_seeded():
    exact, coarse = _sampled(1e-3), _sampled(1e-3, counts=10**6)
    assert max(_rel(coarse.indices, exact.indices).values()) > 1e-3  # 6 mrad/s steps: e4 moves
    a, b, c = (_sampled(1e-3, noise_pose=[0.01, 0.01, 0.01], seed=s) for s in (3, 3, 4))
    assert a.indices == b.indices and a.indices != c.indices
    assert max(_rel(a.indices, exact.indices).values()) > 1e-3


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[controller]\ncounts = 1024\n", "controller.counts"),
        ("[controller]\nnoise_speed = 0.1\n", "controller.noise_speed"),
        ('[controller]\nperiod = 0.001\npose = "odometry"\nnoise_pose = [0.01, 0.0, 0.0]\n', "controller.noise_pose"),
    ],
)
def test_sensor_keys_that_cannot_act_are_refused(tmp_path, text, key):
    f = tmp_path / "s.toml"
    f.write_text(text)
    proc = run_cli("simulate", "--scenario", f, "--out", tmp_path / "o")
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert key in line, line


@pytest.mark.slow(reason="the MuJoCo plant with encoders")
def test_the_mujoco_plant_reads_its_own_wheels_through_the_same_sensor_model():
    """On the reference (no start-up slip) the MuJoCo run with encoders differs from the exact one,
    and both converge (e1 2.8e-4 and 2.9e-4 at T = 20 s, measured)."""
    pytest.importorskip("mujoco")
    from wmrsab.mujoco.sim import run

    on_ref = (2.0, 0.0, math.pi / 2)
    exact, counted = (
        run(wmrsab.paper_scenario(ic=on_ref, controller={"period": 0.002, **c}, simulation={"T": 20.0}))
        for c in ({}, {"counts": 81920})
    )
    assert exact.status == counted.status == "ok"
    assert exact.indices["e4"] != counted.indices["e4"]
    assert counted.indices["e1"] < 1e-3


def test_a_tune_tunes_the_gains_of_the_sampled_controller(tmp_path):
    from test_tune import small

    from wmrsab.tune import from_dict, tune

    spec = small(trials=8, peak=150.0, tune={"batch": 4})
    spec["base"]["controller"] = {"period": 0.002}
    rows = tune(from_dict(spec, "sampled tune"), tmp_path / "t", workers=2)
    assert len(rows) == 8 and rows["mean_e1"].notna().all()
    continuous = tune(from_dict(small(trials=8, peak=150.0, tune={"batch": 4}), "tune"), tmp_path / "c", workers=2)
    assert not rows["mean_e1"].equals(continuous["mean_e1"])  # the period reached the runs


@pytest.mark.parametrize("shape", ["lemniscate", "waypoints", "line"])
def test_every_reference_shape_converges_at_0_1_ms(shape):
    """The held loop integrates the reference robot from the path data (the spline in the driver),
    as the continuous loop does: within 0.5 % at 0.1 ms (measured 1e-5 to 5e-4)."""
    changes = {"reference": {"shape": shape}, "simulation": {"T": 60.0}, "initial": {"q": [0.1, 0.1, 0.0]}}
    c = wmrsab.simulate(wmrsab.paper_scenario(**changes))
    s = wmrsab.simulate(wmrsab.paper_scenario(**changes, controller={"period": 1e-4}))
    assert c.status == s.status == "ok"
    assert max(_rel(s.indices, c.indices).values()) < 5e-3


def test_a_controller_layout_the_driver_does_not_know_stops_in_one_line(monkeypatch):
    """Sizes flow from model.json or stop: a measurement the driver's sensor model does not write."""
    from dataclasses import replace

    from wmrsab._runtime import sampled as rs
    from wmrsab.errors import StaleGeneratedCode

    lay = rs.SampledLayout.of("derived")
    assert len(lay.driver_indices()) == 20
    with pytest.raises(StaleGeneratedCode, match="measures x, y, theta, v, w, i1"):
        replace(lay, measured=(*lay.measured, "i1")).driver_indices()
    with pytest.raises(StaleGeneratedCode, match="reference posture or path data"):
        replace(lay, reference=lay.reference[:2]).driver_indices()
