"""The drive's current limit (simulation.current_limit, motor.I_max): |i| <= I_max on every plant,
and with it the start from rest within traction (derive/closed_loop.drive, docs/modelling.md)."""

import math

import numpy as np
import pytest

import wmrsab
from wmrsab.scenario import with_changes

START = (5.0, 1.0, math.pi)  # of (76): Table 3's gains settle from it with the limit on


def _scenario(limit: bool, **controller) -> wmrsab.Scenario:
    sc = wmrsab.paper_scenario(ic=START)
    changes = {"simulation": {"saturation": True, "current_limit": limit, "T": 20.0}, "motor": {"I_max": 1.5}}
    return with_changes(sc, {**changes, **({"controller": controller} if controller else {})})


@pytest.fixture(scope="module")
def both():
    return {limit: wmrsab.simulate(_scenario(limit)) for limit in (False, True)}


def test_the_limit_holds_the_current_at_every_step_and_the_start_within_traction(both):
    """Measured: 7.3 A and mu_required 2.0 without the limit; 1.500 A and 0.68 with it."""
    free, held = (both[k].actuators() for k in (False, True))
    assert free["peak_abs_I"] > 4 * 1.5 and free["peak_mu_required"] > 1.0
    assert held["peak_abs_I"] <= 1.5 * 1.005 and held["peak_abs_I"] > 1.5 * 0.99  # it binds, and holds
    assert held["peak_mu_required"] < 1.0 and held["time_above_mu"] == 0.0
    assert np.all(np.abs(both[True]["U1"]) <= np.abs(both[True]["U1_raw"]) + 1e-12)  # the drive only lowers U


def test_the_sampled_loop_applies_the_limit_between_updates(both):
    r = wmrsab.simulate(_scenario(True, period=0.002))
    assert r.actuators()["peak_abs_I"] <= 1.5 * 1.005
    assert abs(r.indices["e1"] - both[True].indices["e1"]) < 1e-3 * both[True].indices["e1"]


def test_mujoco_holds_the_limit_and_then_does_not_slip(both):
    """Measured: MuJoCo's e1 within 0.05 % of the analytic run, mu used 0.71 (1.0, sliding, without
    the limit)."""
    pytest.importorskip("mujoco")
    from wmrsab.mujoco.sim import run

    mj = run(_scenario(True))
    assert mj.actuators()["peak_abs_I"] <= 1.5 * (1 + 1e-9)  # exact per MuJoCo step
    assert mj.extra["dense"]["peak_mu_used"] < 0.95
    assert abs(mj.indices["e1"] - both[True].indices["e1"]) < 0.01 * both[True].indices["e1"]
