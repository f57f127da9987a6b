"""Traction (derive/traction.py) and the peaks watched at every step (driver.c struct Monitor):
closed forms, the gate rows' mutations, and the consumers that read them (issue 31)."""

import math
from dataclasses import replace

import numpy as np
import pytest
import sympy as sp

import wmrsab
from derive import plant as P
from derive import symbols as sym
from derive import traction
from wmrsab._runtime.engine import Peaks
from wmrsab.scenario import undisturbed, with_changes

# ---------------------------------------------------------------- the derivation


def _numbers(**over):
    base = {
        sym.m_c: 32.0, sym.d: 0.265, sym.b: 0.1, sym.r_w: 0.125, sym.I_w: 8.0, traction.g: 9.81,
        traction.h_c: 0.175, traction.x_castor: 0.515, sym.theta: 0.3,
    }  # fmt: skip
    return {**base, **over}


@pytest.mark.smoke
def test_at_rest_the_weight_rests_on_the_castor_by_the_lever_rule():
    """h' = 0, h'' = 0, no torque, no friction: N_castor = m g d / x_castor, the wheels share the rest."""
    c = traction.contact(P.derived_variant(), sp.Matrix([0, 0]), sp.Matrix([0, 0]), sp.zeros(3, 1))
    at = {**_numbers(), sym.v: 0.0, sym.w: 0.0}
    N_c = float(c.N_castor.subs(at))
    assert N_c == pytest.approx(32.0 * 9.81 * 0.265 / 0.515, rel=1e-12)
    assert float(c.N[0].subs(at)) == pytest.approx((32.0 * 9.81 - N_c) / 2, rel=1e-12)
    assert float(c.N[1].subs(at)) == pytest.approx((32.0 * 9.81 - N_c) / 2, rel=1e-12)
    assert float(c.mu_required.subs(at)) == 0.0


def test_a_steady_turn_loads_the_outer_wheel_and_needs_the_centripetal_force():
    """v, w constant, no friction: a_C = (-d w^2, v w); the lateral force is m v w, the outer
    (right, for w > 0) wheel carries h_c m v w / b more than the inner one."""
    v, w = 0.5, 0.8
    c = traction.contact(P.derived_variant(), sp.Matrix([0, 0]), sp.Matrix([1.0, -1.0]), sp.zeros(3, 1))
    at = {**_numbers(), sym.v: v, sym.w: w}
    assert float(c.F_lat.subs(at)) == pytest.approx(32.0 * v * w, rel=1e-12)
    assert float((c.N[1] - c.N[0]).subs(at)) == pytest.approx(0.175 * 32.0 * v * w / 0.1, rel=1e-12)
    N_c = 32.0 * (9.81 * 0.265 + 0.175 * 0.265 * w**2) / 0.515  # a_x = -d w^2 pitches the nose down
    assert float(c.N_castor.subs(at)) == pytest.approx(N_c, rel=1e-12)
    N = [float(c.N[i].subs(at)) for i in range(2)]
    lateral = [32.0 * v * w * n / sum(N) for n in N]  # shared as the normal forces
    expect = max(math.hypot(1.0 / 0.125, lateral[i]) / N[i] for i in range(2))
    assert N[0] < N[1]
    assert float(c.mu_required.subs(at)) == pytest.approx(expect, rel=1e-12)


def _mutated(kind):
    real = traction.contact

    def contact(*args, **kw):
        c = real(*args, **kw)
        if kind == "lateral sign":
            return replace(c, F_lat=-c.F_lat)
        if kind == "wheels swapped":
            return replace(c, F_x=sp.Matrix([c.F_x[1], c.F_x[0]]))
        if kind == "no pitch transfer":
            return replace(c, N_castor=c.N_castor.subs(traction.h_c, 0))
        if kind == "no roll transfer":
            return replace(c, N=sp.Matrix([(c.N[0] + c.N[1]) / 2] * 2))
        raise AssertionError(kind)

    return contact


@pytest.mark.parametrize(
    ("kind", "failing"),
    [("lateral sign", "force"), ("wheels swapped", "moment"), ("no pitch transfer", "moment"),
     ("no roll transfer", "moment")],
)  # fmt: skip
def test_the_newton_euler_rows_refuse_a_wrong_contact_force(monkeypatch, kind, failing):
    assert all(r.status == "holds" for r in traction.traction_rows())
    monkeypatch.setattr(traction, "contact", _mutated(kind))
    rows = {("force" if "force:" in r.checked else "moment"): r.status for r in traction.traction_rows()}
    assert rows[failing] == "FAILS", rows


# ---------------------------------------------------------------- the monitor


def test_peaks_are_the_largest_magnitude_and_the_time_above_zero():
    p = Peaks(("a", "b"))
    p.add(np.array([1.0, -2.0]), 0.0)
    p.add(np.array([-3.0, 0.5]), 0.25)
    p.add(np.array([2.0, 0.0]), 0.5)  # 0 is not above
    assert (p.peak("a"), p.peak("b")) == (3.0, 2.0)
    assert (p.time_above("a"), p.time_above("b")) == (0.5, 0.25)
    p.add(np.array([np.nan, 1.0]), 0.1)
    assert math.isnan(p.peak("a"))  # a NaN is never hidden by an earlier peak


@pytest.fixture(scope="module")
def transient():
    """The start (4, -3, pi/2) of (76) with Table 3's gains: the law's demand peaks between two
    0.05 s output samples."""
    return wmrsab.simulate(wmrsab.paper_scenario(ic=(4.0, -3.0, math.pi / 2)))


def test_a_transient_between_two_output_samples_is_caught(transient):
    a = transient.actuators()
    at_samples = np.max(np.abs(np.c_[transient["U1_raw"], transient["U2_raw"]]))
    assert a["peaks_at"] == "every step"
    assert a["peak_abs_U"] > 1.2 * at_samples  # 259 V against 205 V at the samples
    assert a["peak_abs_I"] > 2 * np.max(np.abs(np.c_[transient["i1"], transient["i2"]]))
    assert a["peak_mu_required"] >= np.max(transient["mu_required"])
    assert a["time_above_mu"] > 0 and a["exceeds_mu"]


def test_the_dense_peaks_are_those_of_every_accepted_step_on_the_vm_too():
    """The VM engine watches the same steps in Python: the same peaks and times (a mutated
    driver, e.g. one that watches the state before the step, differs)."""
    sc = with_changes(wmrsab.paper_scenario(ic=(4.0, -3.0, math.pi / 2)), {"simulation": {"T": 1.0}})
    compiled = wmrsab.simulate(sc, backend="compiled").actuators()
    vm = wmrsab.simulate(sc, backend="vm").actuators()
    for key in ("peak_abs_U", "peak_abs_U_applied", "peak_abs_I", "peak_mu_required"):
        assert vm[key] == pytest.approx(compiled[key], rel=1e-9), key
    for key in ("time_above_U_max", "time_above_mu", "time_wheel_lift"):
        assert vm[key] == pytest.approx(compiled[key], abs=1e-12), key


def test_the_sampled_demand_is_read_at_every_update():
    """period = sample: every update is a row, so the driver's peak and time above U_max are the
    rows' maximum and count times T_c (exactly)."""
    sc = with_changes(wmrsab.paper_scenario(ic=(4.0, -3.0, math.pi / 2)), {"controller": {"period": 0.05}})
    r = wmrsab.simulate(sc)
    a = r.actuators()
    dem = np.max(np.abs(np.c_[r["U1_raw"], r["U2_raw"]]), axis=1)
    assert a["peak_abs_U"] == np.max(dem)
    held = dem[: round(sc.simulation.T / 0.05)]  # the updates whose U is held over a period (not the last)
    assert a["time_above_U_max"] == pytest.approx(0.05 * np.count_nonzero(held > 40.0), abs=1e-12)
    assert a["peak_abs_I"] > np.max(np.abs(np.c_[r["i1"], r["i2"]]))  # the currents between updates


def test_a_run_folder_keeps_the_dense_peaks(transient, tmp_path):
    from wmrsab.report.output import write_run

    write_run(transient, tmp_path, figures=False)
    back = wmrsab.Result.load(tmp_path).actuators()
    assert back["peaks_at"] == "every step"
    assert back["peak_abs_U"] == transient.actuators()["peak_abs_U"]


def test_simulate_warns_in_one_line_when_the_run_leaves_the_no_slip_model(tmp_path):
    import contextlib
    import io

    from wmrsab.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()) as out:
        code = main(["simulate", "--out", str(tmp_path / "run")])
    assert code == 0
    lines = [ln for ln in err.getvalue().splitlines() if "no-slip" in ln]
    assert len(lines) == 1 and "ground.mu = 1" in lines[0], err.getvalue()
    assert "traction: rolling without slip needs mu up to" in out.getvalue()
    assert (tmp_path / "run" / "traction.png").is_file()


# ---------------------------------------------------------------- against MuJoCo


@pytest.fixture(scope="module")
def on_the_reference():
    pytest.importorskip("mujoco")
    from wmrsab.mujoco.sim import run

    sc = with_changes(undisturbed(wmrsab.paper_scenario(ic=(2.0, 0.0, math.pi / 2))), {"simulation": {"T": 10.0}})
    return wmrsab.simulate(sc), run(sc)


def test_mujoco_contact_forces_agree_with_the_derived_ones(on_the_reference):
    """Tracking at 0.2 m/s, 0.1 rad/s (after the start, t >= 2 s: far from mu): the wheels' normal
    forces within 3 % of the derived ones, the friction MuJoCo's contacts use within 0.02 of
    mu_required (measured: 2 % and 0.01)."""
    an, mj = on_the_reference
    late = an.t >= 2.0
    for n in ("N1", "N2"):
        assert np.max(np.abs(mj[n][late] - an[n][late]) / an[n][late]) < 0.03, n
    assert np.max(np.abs(mj["mu_used"][late] - an["mu_required"][late])) < 0.02
    assert np.max(an["mu_required"][late]) < 0.2


def test_mujoco_slips_where_the_derived_traction_exceeds_mu():
    """The paper's main start with Table 3's gains: the analytic run needs mu_required 2.8 > mu = 1
    in its first 0.11 s; MuJoCo's wheels slip there (slip ratio above 1, contacts at the friction
    cone) and, once they grip again, nowhere else. Measured: slip ratio > 1 at the samples 0.05 and
    0.1 s, sliding until 0.35 s."""
    pytest.importorskip("mujoco")
    from wmrsab.mujoco.sim import run

    sc = with_changes(wmrsab.paper_scenario(), {"simulation": {"T": 20.0}})
    an, mj = wmrsab.simulate(sc), run(sc)
    above = an.t[an["mu_required"] > an.scenario.ground.mu]
    slipped = mj.t[mj["slip_ratio"] > 1.0]
    assert len(above) and len(slipped)
    assert np.all(slipped <= above.max() + 0.5)  # within half a second of where the model left mu
    assert np.max(mj["mu_used"][mj.t <= above.max()]) > 0.99
    assert np.max(mj["slip_ratio"][mj.t > 1.0]) < 0.2
