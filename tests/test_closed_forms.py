"""Reported quantities against answers computed by hand (issue 34): each on synthetic input with a
known value, including its edges (whole-turn boundaries, signs, an empty run)."""

import math

import numpy as np
import pytest

from wmrsab.result import HEADING_SETTLED, actuator_summary, turns_off, wrap, wrapped_e2

TWO_PI = 2 * math.pi


@pytest.mark.parametrize(
    "last, turns",
    [
        (0.0, 0),
        (0.04, 0),  # settled on the reference
        (TWO_PI - 0.01, 1),  # just below a whole turn: truncation would say 0
        (-TWO_PI + 0.01, -1),
        (TWO_PI + 0.01, 1),
        (2 * TWO_PI - 0.01, 2),
        (TWO_PI - HEADING_SETTLED - 0.01, 0),  # not within HEADING_SETTLED of a turn: not settled there
        (math.pi, 0),
        (-math.pi, 0),
        (math.nan, 0),
    ],
)
@pytest.mark.smoke
def test_turns_off_counts_whole_turns_at_and_near_their_boundaries(last, turns):
    assert turns_off(np.array([1.0, 2.0, last])) == turns


def test_wrap_maps_into_minus_pi_to_pi_and_keeps_the_angle():
    a = np.array([0.0, math.pi - 1e-9, math.pi + 1e-9, -math.pi + 1e-9, 3 * TWO_PI + 0.5, -3 * TWO_PI - 0.5])
    w = wrap(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))
    assert w[4] == pytest.approx(0.5) and w[5] == pytest.approx(-0.5)


def test_wrapped_e2_is_the_trapezoid_of_the_wrapped_square():
    """e_p3 = 2 pi + 0.1 throughout: wrapped it is 0.1, so (78) of it over [0, T] is 0.01 exactly;
    a ramp 0 -> 0.3 over two samples: the trapezoid of 0, 0.0225, 0.09 with dt = 1."""
    t = np.linspace(0.0, 10.0, 11)
    assert wrapped_e2(t, np.full(11, TWO_PI + 0.1), 10.0) == pytest.approx(0.01)
    ramp = wrapped_e2(np.array([0.0, 1.0, 2.0]), np.array([0.0, 0.15, 0.3]), 2.0)
    assert ramp == pytest.approx((0.5 * (0 + 0.0225) + 0.5 * (0.0225 + 0.09)) / 2.0)


def test_actuator_summary_times_the_samples_above_U_max():
    """Samples at 0, 1, 2, 3 s; the demand above 40 V at 1 s and 2 s (either channel, either sign):
    2 s above (each sample counts until the next), peaks the largest magnitudes."""
    t = np.array([0.0, 1.0, 2.0, 3.0])
    demanded = np.array([[10.0, -5.0], [-41.0, 0.0], [0.0, 45.0], [39.0, -39.0]])
    applied = np.clip(demanded, -40, 40)
    current = np.array([[1.0, -2.0], [0.5, 0.0], [-3.0, 0.0], [0.0, 0.0]])
    s = actuator_summary(t, demanded, applied, current, 40.0)
    assert s["time_above_U_max"] == 2.0 and s["exceeds_U_max"]
    assert (s["peak_abs_U"], s["peak_abs_U_applied"], s["peak_abs_I"]) == (45.0, 40.0, 3.0)


def test_an_empty_or_all_nan_run_has_no_peak_and_no_time_above():
    """A run that diverged at its first update: NaN peaks, not a crash (it raised ValueError)."""
    s = actuator_summary(np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)), 40.0)
    assert math.isnan(s["peak_abs_U"]) and s["time_above_U_max"] == 0.0 and not s["exceeds_U_max"]
    nan = np.full((1, 2), np.nan)
    s = actuator_summary(np.zeros(1), nan, nan, nan, 40.0)
    assert math.isnan(s["peak_abs_I"]) and not s["exceeds_U_max"]


def test_one_controller_step_is_forward_euler_of_its_states_and_odometry():
    """xc_{k+1} = xc_k + T_c f(t_k, xc_k, m_k): the odometry arc advances by T_c v_k (the
    measurement at t_k, not a semi-implicit v_{k+1}) and z1 by T_c e(t_k), at any state."""
    import wmrsab
    from wmrsab._runtime.controller import DiscreteController
    from wmrsab.parameters import parameter_vector
    from wmrsab.reference import build

    sc = wmrsab.paper_scenario(controller={"period": 0.01})
    ctl = DiscreteController(parameter_vector(sc), build(sc))
    rng = np.random.default_rng(7)
    names = ctl.state_names
    for _ in range(5):
        xc = rng.uniform(-1.0, 1.0, len(names))
        m = np.array([*rng.uniform(-2, 2, 2), rng.uniform(-3, 3), rng.uniform(0.05, 0.5), rng.uniform(-1, 1)])
        T_c = float(rng.uniform(0.001, 0.02))
        t = float(rng.uniform(0, 50))
        y, nxt, _ = ctl.update(t, xc, m, T_c)
        out = dict(zip(ctl.outputs, y))
        v = m[ctl.measured.index("v")]
        k = names.index("h1_odo")
        assert nxt[k] == pytest.approx(xc[k] + T_c * v, rel=1e-15, abs=1e-15)
        for i in (1, 2):
            z = names.index(f"z1_{i}")
            assert nxt[z] == pytest.approx(xc[z] + T_c * out[f"e{i}"], rel=1e-14, abs=1e-15)


def _sensor(counts=0, odometry=False, noise=None, T_c=0.01):
    from wmrsab._runtime.controller import Sensor

    r_w, b = 0.125, 0.1
    return Sensor(np.array([counts, 1.0 if odometry else 0.0, r_w, b]), noise, T_c), r_w, b


@pytest.mark.parametrize("slot", range(5))
def test_each_noise_slot_reaches_its_own_channel_in_its_own_unit(slot):
    """Slots 0-2 add to x, y, theta (m, m, rad); 3 and 4 to the left and right wheel speeds
    (rad/s), which reach v = r (wR + wL) / 2 and w = r (wR - wL) / (2 b): by hand."""
    n = 0.3
    noise = np.zeros((2, 5))
    noise[1, slot] = n
    clean, r_w, b = _sensor()
    noisy, _, _ = _sensor(noise=noise)
    pose, phi, omega = np.array([1.0, 2.0, 0.5]), np.array([3.0, 4.0]), np.array([1.6, 2.4])
    for k in (0, 1):
        want = clean(k, pose, phi, omega).copy()
        got = noisy(k, pose, phi, omega).copy()
    expected = want.copy()
    if slot < 3:
        expected[slot] += n
    else:
        sign = -1.0 if slot == 3 else 1.0  # slot 3: the left wheel
        expected[3] += r_w * n / 2
        expected[4] += sign * r_w * n / (2 * b)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(want, [*pose, r_w * (1.6 + 2.4) / 2, r_w * (2.4 - 1.6) / (2 * b)], atol=1e-15)


def test_encoder_speeds_are_count_differences_over_the_period_by_hand():
    counts, T_c = 1000, 0.01
    enc, r_w, b = _sensor(counts=counts, T_c=T_c)
    pose = np.zeros(3)
    first = enc(0, pose, np.array([0.01, 0.02]), np.zeros(2)).copy()
    assert first[3] == 0.0 and first[4] == 0.0  # at rest at t = 0
    phi = np.array([0.01 + 0.0158, 0.02 + 0.0241])
    m = enc(1, pose, phi, np.zeros(2))
    step = 2 * math.pi / counts
    wl = (math.floor(phi[0] / step) - math.floor(0.01 / step)) * step / T_c
    wr = (math.floor(phi[1] / step) - math.floor(0.02 / step)) * step / T_c
    assert m[3] == pytest.approx(r_w * (wl + wr) / 2, abs=1e-12)
    assert m[4] == pytest.approx(r_w * (wr - wl) / (2 * b), abs=1e-12)


def test_the_noise_array_is_sigma_times_the_seeded_normals_in_slot_order():
    import wmrsab
    from wmrsab.sampled import sensor_noise

    sc = wmrsab.paper_scenario(controller={"period": 0.01, "noise_pose": [0.1, 0.2, 0.3], "noise_speed": [4.0, 5.0]})
    got = sensor_noise(sc, 7)
    z = np.random.default_rng(sc.controller.seed).standard_normal((8, 5))
    np.testing.assert_array_equal(got, z * np.array([0.1, 0.2, 0.3, 4.0, 5.0]))


CHATTER_HZ = 5.0  # driver.c: the corner of the chattering filter


def _chatter_closed_form(A: float, f: float, T_c: float, n: int) -> float:
    """The steady-state RMS over k >= (n - 1) / 2 of A sin(2 pi f k T_c) through two backward-Euler
    high-pass filters H(z) = a (1 - 1/z) / (1 - a/z), a = tau / (tau + T_c): amplitude A |H|^2, phase
    2 arg H, by hand (the start's transient decays as a^k, below 1e-100 in the window)."""
    tau = 1 / (2 * math.pi * CHATTER_HZ)
    a = tau / (tau + T_c)
    z = np.exp(1j * 2 * math.pi * f * T_c)
    H = a * (1 - 1 / z) / (1 - a / z)
    k = np.arange(n)
    k = k[2 * k >= n - 1]
    y = A * abs(H) ** 2 * np.sin(2 * math.pi * f * k * T_c + 2 * np.angle(H))
    return float(np.sqrt(np.mean(y**2)))


@pytest.mark.parametrize("f", [0.5, CHATTER_HZ, 50.0, 240.0])
@pytest.mark.smoke
def test_chatter_rms_is_the_filters_closed_form_on_a_sine(f):
    """chatter_rms on a sine, below, at and above the corner, against the filters' response by hand;
    a changed coefficient (a = T_c / (tau + T_c) divides it by about 3,000) or one stage fails."""
    from wmrsab._runtime.controller import chatter_rms

    T_c, n, A = 0.001, 20001, 3.0
    u = A * np.sin(2 * math.pi * f * np.arange(n) * T_c)
    assert chatter_rms(u, T_c) == pytest.approx(_chatter_closed_form(A, f, T_c, n), rel=1e-9)


def test_chatter_rms_at_the_corner_tends_to_a_quarter_of_the_power():
    """Two first-order stages at their corner pass 1/2 of the amplitude (1/sqrt 2 each) as T_c -> 0:
    RMS A / (2 sqrt 2). A constant U has no chattering at all (the filters start at rest)."""
    from wmrsab._runtime.controller import chatter_rms

    T_c, A = 1e-4, 2.0
    n = round(20 / T_c) + 1
    u = A * np.sin(2 * math.pi * CHATTER_HZ * np.arange(n) * T_c)
    assert chatter_rms(u, T_c) == pytest.approx(A / (2 * math.sqrt(2)), rel=2e-3)
    assert chatter_rms(np.full(1001, 7.0), 0.01) == 0.0


def test_chatter_rms_of_a_sampled_run_is_its_voltages_through_the_filter():
    """The sampled loop's chatter_rms is the filter on its own U1 at every update (one sample per
    update: output sample = period)."""
    import wmrsab
    from wmrsab._runtime.controller import chatter_rms

    T_c = 0.01
    sc = wmrsab.paper_scenario(controller={"period": T_c}, simulation={"T": 4.0, "sample": T_c, "h_max": T_c})
    r = wmrsab.simulate(sc)
    assert r.extra["chatter_rms"] == pytest.approx(max(chatter_rms(r["U1"], T_c), chatter_rms(r["U2"], T_c)), rel=1e-12)


def _synthetic_run(t, e_p1, e_p3=None, U1=None, status="ok", dense=None):
    """A Result with hand-made series (everything else zero): what row_of reads."""
    import wmrsab
    from wmrsab.result import Result, Status

    zero = np.zeros_like(t)
    cols = dict.fromkeys(("e_p2", "U2", "U1_raw", "U2_raw", "i1", "i2"), zero)
    cols.update(e_p1=np.asarray(e_p1, float), e_p3=zero if e_p3 is None else np.asarray(e_p3, float))
    cols["U1"] = zero if U1 is None else np.asarray(U1, float)
    cols["U1_raw"] = cols["U1"]
    indices = dict.fromkeys(("e1", "e2", "e3", "e4", "e2_wrapped"), 0.0)
    extra = {"dense": dense} if dense else {}
    return Result(wmrsab.paper_scenario(), t, cols, Status(status), "", indices=indices, extra=extra)


@pytest.mark.parametrize(
    "e_p1, settled",
    [
        ([0.2, 0.1, 0.06, 0.04, 0.01, 0.0], 3.0),  # below 0.05 m from t = 3 s on
        ([0.2, 0.01, 0.06, 0.04, 0.01, 0.0], 3.0),  # a dip in and out again does not count
        ([0.01, 0.0, 0.0, 0.0, 0.0, 0.0], 0.0),  # inside from the start
        ([0.2, 0.1, 0.06, 0.04, 0.01, 0.06], math.nan),  # outside at the end: not settled
        ([0.2, -0.1, 0.049, -0.049, 0.0, 0.0], 2.0),  # |e| by its magnitude, signs either way
        ([0.2, 0.1, 0.05, 0.04, 0.0, 0.0], 2.0),  # the boundary itself is inside
    ],
)
def test_settling_time_is_the_first_sample_after_the_last_one_outside(e_p1, settled):
    from wmrsab.sweep.run import row_of

    row = row_of(0, _synthetic_run(np.arange(6.0), e_p1))
    assert row["settling_time"] == settled or (math.isnan(settled) and math.isnan(row["settling_time"]))


def test_settling_time_counts_the_heading_modulo_whole_turns():
    from wmrsab.sweep.run import SETTLE_HEADING, row_of

    t = np.arange(4.0)
    heading = [1.0, 2 * math.pi + 2 * SETTLE_HEADING, 2 * math.pi + SETTLE_HEADING / 2, -2 * math.pi]
    assert row_of(0, _synthetic_run(t, np.zeros(4), e_p3=heading))["settling_time"] == 2.0
    diverged = row_of(0, _synthetic_run(t, np.zeros(4), status="diverged"))
    assert math.isnan(diverged["settling_time"]) and math.isnan(diverged["control_energy"])


def test_control_energy_is_the_trapezoid_of_the_squared_applied_voltages():
    """U1 = 2 t on [0, 3] s (U2 = 0): the trapezoid at the samples t = 0, 1, 2, 3 is
    sum (4 t_k^2 + 4 t_{k+1}^2) / 2 = 2 (0 + 1) + 2 (1 + 4) + 2 (4 + 9) = 38 (the integral is 36)."""
    from wmrsab.sweep.run import row_of

    t = np.arange(4.0)
    assert row_of(0, _synthetic_run(t, np.zeros(4), U1=2 * t))["control_energy"] == 38.0


def test_dense_peaks_replace_the_samples_and_flag_a_peak_between_them():
    """A run that watched every step reports its peaks from there: a peak of 50 V between samples
    that never exceed 40 V sets exceeds_U_max, with no time above at the samples."""
    dense = {"peak_abs_U": 50.0, "peak_abs_U_applied": 50.0, "peak_abs_I": 1.0, "time_above_U_max": 0.0}
    t = np.arange(4.0)
    a = _synthetic_run(t, np.zeros(4), U1=[0.0, 39.0, -39.0, 0.0], dense=dense).actuators()
    assert a["peaks_at"] == "every step" and a["peak_abs_U"] == 50.0 and a["exceeds_U_max"]
    b = _synthetic_run(t, np.zeros(4), U1=[0.0, 39.0, -39.0, 0.0]).actuators()
    assert b["peaks_at"] == "output samples" and b["peak_abs_U"] == 39.0 and not b["exceeds_U_max"]


@pytest.mark.parametrize("delay", [0, 1])
def test_between_updates_the_plant_sees_the_held_voltage_and_nothing_else(delay):
    """One period of the sampled loop, k to k + 1, is the held loop (closed_loop_zoh) integrated with U
    held at U_k (delay 0) or U_{k-1} (delay 1; 0 before the first update): DOP853 at 1e-12 from the
    run's own state at t_k lands on its state at t_{k+1}. Holding the other voltage fails it."""
    import casadi as ca
    from scipy.integrate import solve_ivp

    import wmrsab
    from wmrsab._runtime.generated import load_model
    from wmrsab._runtime.sampled import SampledLayout
    from wmrsab.parameters import parameter_vector

    T_c = 0.01
    sim = {"T": 0.1, "sample": T_c, "h_max": T_c / 4, "rtol": 1e-10, "atol": 1e-10}
    sc = wmrsab.paper_scenario(controller={"period": T_c, "delay": delay}, simulation=sim)
    r = wmrsab.simulate(sc)
    model, lay = load_model(), SampledLayout.of(sc.simulation.variant)
    f = ca.Function.load(str(model.root / "casadi" / f"closed_loop_{lay.loop}.casadi"))
    p = np.r_[parameter_vector(sc, model), 0.0, 0.0]
    X = np.column_stack([r[n] for n in lay.state])
    U = np.c_[r["U1"], r["U2"]]
    d = np.zeros(f.size1_in(3))
    for k in (0, 1, 4, 8):
        held = U[k] if delay == 0 else (U[k - 1] if k else np.zeros(2))
        for hold, lands in ((held, True), (U[k + 1] if delay == 0 else U[k], False)):
            p[-2:] = hold
            sol = solve_ivp(
                lambda t, x: np.asarray(f(t, x, p, d)).ravel(), (r.t[k], r.t[k + 1]), X[k], method="DOP853",
                rtol=1e-12, atol=1e-12,
            )  # fmt: skip
            close = np.allclose(sol.y[:, -1], X[k + 1], rtol=1e-6, atol=1e-8)
            assert close == lands, (k, hold, np.max(np.abs(sol.y[:, -1] - X[k + 1])))


def test_odometry_is_forward_euler_of_the_measured_speeds_by_hand():
    """Dead reckoning from the known start: x_k = x_{k-1} + T_c v_k cos(theta_{k-1}), the same for y
    with sin, theta_k = theta_{k-1} + T_c w_k (the heading of the step before: forward Euler, as
    documented). The semi-implicit order (theta first, then x, y with the new heading) fails it."""
    T_c = 0.01
    odo, r_w, b = _sensor(odometry=True, T_c=T_c)
    start = np.array([1.0, 2.0, 0.5])
    m0 = odo(0, start, np.zeros(2), np.zeros(2)).copy()
    np.testing.assert_array_equal(m0[:3], start)
    x, y, th = start
    for k, omega in ((1, np.array([1.6, 2.4])), (2, np.array([3.0, 1.0]))):
        m = odo(k, np.zeros(3), np.zeros(2), omega).copy()  # the true pose is not read
        v, w = r_w * (omega[0] + omega[1]) / 2, r_w * (omega[1] - omega[0]) / (2 * b)
        x, y, th = x + T_c * v * math.cos(th), y + T_c * v * math.sin(th), th + T_c * w
        np.testing.assert_allclose(m[:3], [x, y, th], rtol=0, atol=1e-15)
