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
