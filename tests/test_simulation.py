"""The compiled closed loop: convergence, an independent reference, closed-form cases, status."""

import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import wmrsab
from wmrsab._runtime.compile import compiled_library
from wmrsab._runtime.engine import engine
from wmrsab._runtime.generated import load_model
from wmrsab.reference import build as build_reference
from wmrsab.simulate import initial_state, parameter_vector

SMOOTH = {"switching": "smooth", "friction_sign": "smooth"}


def _with_sim(sc, **kw):
    return replace(sc, simulation=replace(sc.simulation, **kw))


def test_paper_run_converges_and_indices_are_defined_as_77_80():
    r = wmrsab.simulate(wmrsab.paper_scenario())
    assert r.status == "ok" and set(r.indices) == {"e1", "e2", "e3", "e4", "e2_wrapped"}
    # posture error small at the end (the disturbances leave a small oscillation), and that late
    # oscillation is the model's, not the integrator's: a run one refinement finer draws the same one
    late = r.t > 80
    assert np.max(np.abs(np.c_[r["e_p1"], r["e_p2"]][late])) < 0.05
    from wmrsab.simulate import refined

    fine = wmrsab.simulate(replace(r.scenario, simulation=refined(r.scenario.simulation)))
    assert np.max(np.abs(np.c_[r["e_p1"], r["e_p2"]][late] - np.c_[fine["e_p1"], fine["e_p2"]][late])) < 1e-4
    # (77)-(80) recomputed by the trapezoid rule from a densely sampled 10 s run
    dense = {"T": 10.0, "integrator": "fixed", "h": 5e-4, "h_start": 5e-4, "sample": 5e-4}
    r = wmrsab.simulate(wmrsab.paper_scenario(simulation=dense))
    T = r.scenario.simulation.T
    checks = {
        "e1": r["e_p1"] ** 2 + r["e_p2"] ** 2,
        "e2": r["e_p3"] ** 2,
        "e3": r["e1"] ** 2 + r["e2"] ** 2,
        "e4": r["edot1"] ** 2 + r["edot2"] ** 2,
    }
    for k, integrand in checks.items():
        assert np.trapezoid(integrand, r.t) / T == pytest.approx(r.indices[k], rel=1e-4), k


def test_indices_move_less_than_0p1_percent_when_the_step_is_halved():
    sc = wmrsab.paper_scenario(simulation={"integrator": "fixed"})
    half = _with_sim(sc, h=sc.simulation.h / 2, h_start=sc.simulation.h_start / 2)
    a, b = wmrsab.simulate(sc).indices, wmrsab.simulate(half).indices
    for k in a:
        assert abs(a[k] - b[k]) <= 1e-3 * abs(b[k]), (k, a[k], b[k])


@pytest.mark.slow(reason="an explicit solver on the stiff loop, in Python")
def test_matches_scipy_dop853():
    """Same model (CasADi-compiled RHS), independent integrator: DOP853 at rtol 1e-10, 20 s.

    Smoothed signs: an adaptive solver at rtol 1e-10 cannot step through sign() chattering.
    Tolerance: 1e-5 m / rad on the posture (the ETDRK4 run uses its default steps)."""
    sc = wmrsab.paper_scenario(simulation={**SMOOTH, "T": 20.0})
    p, x0 = parameter_vector(sc), initial_state(sc)
    f = ca.external("closed_loop_derived", str(compiled_library(load_model().root)))
    sol = solve_ivp(
        lambda t, x: np.asarray(f(t, x, p, np.zeros(6))).ravel(),  # the circle: no path data
        (0, 20.0),
        x0,
        method="DOP853",
        rtol=1e-10,
        atol=1e-10,
        t_eval=np.arange(0, 20.0001, 1.0),
    )
    assert sol.success
    r = wmrsab.simulate(sc)
    ours = np.array([np.interp(sol.t, r.t, r.states[:, i]) for i in range(3)])
    assert np.max(np.abs(ours - sol.y[:3])) < 1e-5
    for k, j in zip(("e1", "e2", "e3", "e4"), range(-4, 0)):
        assert r.indices[k] == pytest.approx(sol.y[j, -1] / 20.0, rel=5e-4)  # e3 (small) differs most: 1.2e-4


def _observed_orders(motor: dict, hs: np.ndarray, span: float = 2.0) -> np.ndarray:
    """Fitted orders between successive steps hs over [5, 5 + span] s, on v, w, i1, i2."""
    sc = wmrsab.paper_scenario(simulation=SMOOTH, motor=motor)
    p, x0, eng, circle = parameter_vector(sc), initial_state(sc), engine(), build_reference(sc)
    xs = eng.run("derived", x0, p, 0.0, 1e-4, 1, 50000, circle).states[-1]  # past the start-up transient
    n_ref = 100000
    ref = eng.run("derived", xs, p, 5.0, span / n_ref, 1, n_ref, circle).states[-1]
    block = [load_model().state.index(n) for n in ("v", "w", "i1", "i2")]
    errs = [
        np.max(np.abs(eng.run("derived", xs, p, 5.0, h, 1, round(span / h), circle).states[-1] - ref)[block])
        for h in hs
    ]
    return np.diff(np.log(errs)) / np.diff(np.log(hs))


def test_etdrk4_has_classical_order_4_on_a_mildly_stiff_motor():
    """L_m = 0.05 H (R/L = 32 1/s): h |lambda| < 1 over the steps, so the classical order shows.
    A wrong coefficient of the step would show here as order <= 3."""
    orders = _observed_orders({"L_m": 0.05}, np.array([0.02, 0.01, 0.005, 0.0025]))
    assert np.all((orders > 3.8) & (orders < 4.3)), orders  # measured 4.11, 3.94, 3.96


def test_observed_order_on_the_paper_motor():
    """R/L = 1600 1/s and the back-EMF/velocity-feedback coupling (about 1e5 1/s): h |lambda| >~ 1
    at every usable step, and Cox-Matthews ETDRK4 shows its stiff order reduction (about 3)."""
    orders = _observed_orders({}, np.array([0.0025, 0.00125, 0.000625]))
    assert np.all((orders > 2.9) & (orders < 3.5)), orders  # measured 3.26, 3.10: order 3, not 4


def test_open_loop_straight_line_reaches_the_closed_form_speed():
    """Equal constant voltages, no Coulomb friction: a linear system with a closed-form v_ss."""
    m = load_model()
    plant = ca.external("plant_derived", str(compiled_library(m.root)))
    sc = wmrsab.with_changes(wmrsab.Scenario(), {"robot": {"f_c": 0.0}})
    r, mo = sc.robot, sc.motor
    pp = parameter_vector(sc, m, names=m.plant_params)
    U = 12.0
    sol = solve_ivp(
        lambda t, x: np.asarray(plant(x, [U, U], [0, 0, 0], [0, 0], pp)).ravel(),
        (0, 5),
        np.zeros(len(m.plant_state)),
        method="Radau",
        rtol=1e-10,
        atol=1e-12,
    )
    k = mo.r_g * r.r_w
    v_ss = 2 * mo.K_m * U / (k * mo.R_m) / (r.f_v + 2 * mo.B_m / k**2 + 2 * mo.K_m * mo.K_b / (k**2 * mo.R_m))
    assert sol.y[m.plant_state.index("v"), -1] == pytest.approx(v_ss, rel=1e-8)
    assert abs(sol.y[m.plant_state.index("w"), -1]) < 1e-12  # no turning


def test_divergence_is_a_status_and_keeps_the_series():
    sim = {"integrator": "fixed", "h": 0.25, "h_start": 0.25, "sample": 0.25, "refine_on_divergence": False}
    r = wmrsab.simulate(wmrsab.paper_scenario(simulation=sim))
    assert r.status == "diverged" and "diverged at t =" in r.message
    assert 1 < len(r.t) < 401 and np.all(np.isfinite(r.states))
    assert all(math.isnan(v) for v in r.indices.values())


def test_a_numerical_divergence_is_refined_at_a_quarter_step():
    coarse = {"integrator": "fixed", "h": 0.25, "h_start": 0.25, "sample": 0.25}
    r = wmrsab.simulate(wmrsab.paper_scenario(simulation=coarse))
    assert r.status == "ok" and r.scenario.simulation.h == 0.0625
    assert "after a numerical divergence at h = 0.25 s" in r.message
    r = wmrsab.simulate(
        wmrsab.paper_scenario(simulation={"integrator": "fixed", "h": 1.0, "h_start": 1.0, "sample": 1.0})
    )
    assert r.status == "diverged" and "and again at a quarter of the step" in r.message


def test_paper_scenario_overrides():
    sc = wmrsab.paper_scenario(ic=(1.0, -1.0, math.pi / 2), gains={"k3": 35})
    assert sc.initial.q == (1.0, -1.0, math.pi / 2) and sc.gains.k3 == (35.0, 35.0)
    with pytest.raises(wmrsab.ScenarioError, match=r"gains\.k9"):
        wmrsab.paper_scenario(gains={"k9": 1})


def test_results_keep_states_and_outputs_apart_and_refuse_a_mismatch():
    from wmrsab.result import Status, from_arrays

    sc = wmrsab.paper_scenario()
    t = np.array([0.0, 1.0])
    states, outputs = np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([[1.0, 9.0], [3.0, 9.0]])
    r = from_arrays(sc, t, states, ("i1", "x"), outputs, ("i1", "U1"), Status.OK, "ok")
    assert list(r.columns) == ["i1", "x", "U1"] and np.array_equal(r.states, states)
    with pytest.raises(ValueError, match="the output i1 differs from the state i1"):
        from_arrays(sc, t, states, ("i1", "x"), outputs[:, ::-1], ("i1", "U1"), Status.OK, "ok")
    with pytest.raises(ValueError, match="3 outputs for 2 names"):  # no silent truncation
        from_arrays(sc, t, states, ("i1", "x"), np.c_[outputs, outputs[:, :1]], ("i1", "U1"), Status.OK, "ok")


@pytest.mark.parametrize("orders", [(1, 1, 1), (3, 2, 0)])
def test_the_emitted_law_63_and_adaptation_65_match_a_transcription_of_the_paper(orders):
    """(63) and (65) as printed, with Y of (43), written out here in NumPy independently of derive/,
    against the generated sab_law at seeded random inputs (sign switching: eps_s = 0)."""
    import json

    m1, m2, m3 = orders
    sc = wmrsab.paper_scenario(gains={"m1": m1, "m2": m2, "m3": m3, "e0": [0.1, -0.2], "edot0": [0.05, 0.3]})
    model = load_model()
    names = json.loads((model.root / "model.json").read_text())["sab_params"]
    p = parameter_vector(sc, model, names=tuple(names))
    law = ca.Function.load(str(model.root / "casadi" / "sab_law.casadi"))
    g, top = sc.gains, 3  # MAX_TAYLOR_ORDER: Y has 1 + 3 * 3 entries, the unused ones masked
    rng = np.random.default_rng(63)
    for _ in range(20):
        t = rng.uniform(0, 100)
        z1, z2, z3, hdd = (rng.uniform(-2, 2, 2) for _ in range(4))
        theta_hat = rng.uniform(-1, 1, 2 * (1 + 3 * top))
        U, theta_dot, _ = (np.asarray(v, float).ravel() for v in law(t, z1, z2, z3, hdd, theta_hat, p))
        for i in (0, 1):
            k1, k2, k3 = g.k1[i], g.k2[i], g.k3[i]
            Y = [1.0]
            Y += [(z1[i] - g.e0[i] * t) ** q if q <= m1 else 0.0 for q in range(1, top + 1)]
            Y += [(z2[i] - g.e0[i]) ** q if q <= m2 else 0.0 for q in range(1, top + 1)]
            Y += [(z3[i] - g.edot0[i]) ** q if q <= m3 else 0.0 for q in range(1, top + 1)]
            Y = np.array(Y)
            th = theta_hat[i * len(Y) : (i + 1) * len(Y)]
            S = z3[i] + k1 * z2[i] + z1[i] + k2 * (z2[i] + k1 * z1[i])
            want_U = (
                hdd[i] + (1 + k1 * k2) * z2[i] + (k1 + k2) * z3[i] + (z2[i] + k1 * z1[i]) + k3 * S + th @ Y
                + g.rho[i] * np.sign(S)
            )  # fmt: skip
            assert U[i] == pytest.approx(want_U, rel=1e-10, abs=1e-10)
            np.testing.assert_allclose(
                theta_dot[i * len(Y) : (i + 1) * len(Y)], g.gamma[i] * S * Y, rtol=1e-10, atol=1e-10
            )
