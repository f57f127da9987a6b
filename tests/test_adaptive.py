"""The error-controlled ETDRK4 step (the default integrator): accuracy against a converged fixed
step, tolerance refinement, the VM mirror of the compiled loop, step-size underflow, far starts."""

from __future__ import annotations

import functools
import itertools

import numpy as np
import pytest

import wmrsab
from wmrsab.errors import ScenarioError

FINE = {"integrator": "fixed", "h": 2.5e-4, "h_start": 2.5e-4}  # converged: 1e-8 on the indices at 5e-4


@functools.cache
def _converged(switching: str) -> wmrsab.Result:
    """The fixed 0.25 ms run over 20 s that four tests compare with: computed once per switching law."""
    sim = {"T": 20.0, "switching": switching, "friction_sign": switching}
    return wmrsab.simulate(wmrsab.paper_scenario(simulation={**sim, **FINE}))


def _worst(a: dict, b: dict) -> float:
    return max(abs(a[k] - b[k]) / abs(b[k]) for k in b)


@pytest.mark.parametrize("switching", ["sign", "smooth"])
@pytest.mark.slow(reason="a converged fixed-step reference at 100 s")
def test_defaults_are_within_1e_4_of_a_converged_fixed_step(switching):
    sim = {"T": 20.0, "switching": switching, "friction_sign": switching}
    r = wmrsab.simulate(wmrsab.paper_scenario(simulation=sim))
    ref = _converged(switching)
    assert r.status == "ok" and r.extra["integrator"] == "adaptive"
    assert _worst(r.indices, ref.indices) < 1e-4
    # the states at every sample, not only the indices at T
    assert np.max(np.abs(r.q - ref.q)) < 1e-4


@pytest.mark.parametrize("switching", ["sign", "smooth"])
def test_tightening_the_tolerance_converges_towards_the_reference(switching):
    sim = {"T": 20.0, "switching": switching, "friction_sign": switching}
    ref = _converged(sim["switching"]).indices
    errors, steps = [], []
    for rtol in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
        r = wmrsab.simulate(wmrsab.paper_scenario(simulation={**sim, "rtol": rtol, "atol": rtol * 1e-2}))
        assert r.status == "ok", r.message
        errors.append(_worst(r.indices, ref))
        steps.append(r.extra["steps_accepted"])
    assert all(a < b for a, b in itertools.pairwise(steps))  # the tolerance is what sets the step
    # not monotonic on the way (errors of either sign partly cancel by T); at 1e-6 the sign law is
    # at 1.6e-6 (the held sign's O(h)), the smoothed run at 5e-8 (measured)
    assert errors[-1] < errors[0] / 3 and errors[-1] < 5e-6, errors


def test_the_index_integrals_tolerance_buys_their_accuracy_for_a_few_steps():
    """index_tol holds J_e1..J_e4 (which feed nothing back) tighter than the states: on the smoothed
    run the e4 integral's start-up error falls (measured 5.5e-5 -> 9.1e-6 at T = 20 s) for 852 ->
    993 steps, all at the start (4,052 -> 4,193 at T = 100 s); with index_tol = 1 they are held like
    any state."""
    sim = {"T": 20.0, "switching": "smooth", "friction_sign": "smooth"}
    ref = _converged(sim["switching"]).indices
    loose = wmrsab.simulate(wmrsab.paper_scenario(simulation={**sim, "index_tol": 1.0}))
    tight = wmrsab.simulate(wmrsab.paper_scenario(simulation=sim))  # the default, 1e-3
    e_loose, e_tight = (abs(r.indices["e4"] - ref["e4"]) / ref["e4"] for r in (loose, tight))
    assert e_tight < e_loose / 2, (e_loose, e_tight)
    assert loose.extra["steps_accepted"] < tight.extra["steps_accepted"] < 1.25 * loose.extra["steps_accepted"]


@pytest.mark.parametrize("switching", ["sign", "smooth"])
def test_the_currents_loose_tolerance_saves_steps_not_accuracy(switching):
    """current_tol = 10 (the default) lets the armature currents, whose local errors mostly decay
    within L/R, stop setting the step: measured at T = 20 s, 1,834 -> 1,010 steps (sign law) and 1,702 ->
    993 (smoothed), every index still within 1.1e-5 of the converged run."""
    sim = {"T": 20.0, "switching": switching, "friction_sign": switching}
    ref = _converged(sim["switching"]).indices
    held = wmrsab.simulate(wmrsab.paper_scenario(simulation={**sim, "current_tol": 1.0}))
    loose = wmrsab.simulate(wmrsab.paper_scenario(simulation=sim))
    assert loose.extra["steps_accepted"] < 0.7 * held.extra["steps_accepted"], (loose.extra, held.extra)
    assert _worst(loose.indices, ref) < 5e-5 and _worst(held.indices, ref) < 5e-5


def test_outputs_land_exactly_on_the_sample_times():
    r = wmrsab.simulate(wmrsab.paper_scenario(simulation={"T": 5.0, "sample": 0.1}))
    assert np.array_equal(r.t, 0.1 * np.arange(51))


def test_vm_mirror_takes_the_same_steps_as_the_compiled_loop():
    sc = wmrsab.paper_scenario(simulation={"T": 2.0})
    a, b = wmrsab.simulate(sc), wmrsab.simulate(sc, backend="vm")
    assert b.engine == "casadi-vm"
    for key in ("steps_accepted", "steps_rejected", "h_smallest"):
        assert a.extra[key] == b.extra[key], key
    assert np.max(np.abs(a.states - b.states)) < 1e-9


def test_the_vm_mirror_traces_every_accepted_step():
    from wmrsab._runtime.engine import StepStats, engine
    from wmrsab.reference import build
    from wmrsab.simulate import adaptive_settings, initial_state, parameter_vector

    sc = wmrsab.paper_scenario(simulation={"T": 2.0})
    sim, vm, ref = sc.simulation, engine("vm"), build(sc)
    p, trace = parameter_vector(sc), []
    a, stats = adaptive_settings(vm, sim.variant, sim), StepStats(trace=trace)
    c = vm.step_ladder(sim.variant, p, ref, a)
    vm.run_adaptive(sim.variant, initial_state(sc), p, c, 0.0, 40, round(sim.sample / sim.h_max), ref, a, stats)
    t, h = np.array(trace).T
    assert len(trace) == stats.accepted and stats.rejected > 0
    assert np.allclose(t[1:], t[:-1] + h[:-1]) and t[0] == 0.0 and np.isclose(t[-1] + h[-1], 2.0)


def test_a_tolerance_no_step_can_meet_is_accepted_at_the_step_floor_and_said():
    sim = {"T": 2.0, "levels": 2, "rtol": 1e-12, "atol": 1e-14}
    r = wmrsab.simulate(wmrsab.paper_scenario(simulation=sim))
    assert r.status == "ok" and r.extra["steps_forced"] > 0
    assert f"{r.extra['steps_forced']} steps at the smallest step h_max / 2^levels = 0.00625 s" in r.message


def test_the_other_integrators_keys_are_refused_not_ignored():
    with pytest.raises(ScenarioError, match=r"simulation.h: applies to integrator = 'fixed' only"):
        wmrsab.paper_scenario(simulation={"h": 0.02})
    with pytest.raises(ScenarioError, match=r"simulation.h_max: applies to integrator = 'adaptive' only"):
        wmrsab.paper_scenario(simulation={"integrator": "fixed", "h_max": 0.05})
    with pytest.raises(ScenarioError, match=r"simulation\.sample: must be a whole multiple of simulation\.h_max"):
        wmrsab.paper_scenario(simulation={"h_max": 0.03})


# 147 starts up to 8 m from the reference's start (the grid of benchmarks/bench.py: far_starts)
FAR = [
    (float(x), float(y), th)
    for x, y, th in itertools.product(
        np.linspace(-6, 10, 7), np.linspace(-8, 8, 7), (0.0, 2 * np.pi / 3, 4 * np.pi / 3)
    )
]


def _diverged(sim: dict) -> int:
    out = 0
    for x, y, th in FAR:
        sc = wmrsab.paper_scenario(ic=(x, y, th), simulation=sim)
        out += wmrsab.simulate(sc).status != "ok"
    return out


def test_no_far_start_diverges_and_the_grid_can_catch_a_divergence():
    assert len(FAR) == 147
    assert _diverged({}) == 0
    # the same grid with the step held at h_max (no halving allowed, a tolerance that accepts all):
    # the fixed 25 ms step diverges on some of these starts, so the check above can fail
    assert _diverged({"levels": 0, "rtol": 1e9, "atol": 1e9}) > 0


def test_the_coefficient_ladder_matches_scipy_expm_at_every_level():
    from scipy.linalg import expm

    from wmrsab._runtime.etd import ladder

    rng = np.random.default_rng(0)
    L = rng.normal(size=(4, 4)) * 300 - np.eye(4) * 1500  # of the size of the paper's block

    def phis(A):
        M = np.zeros((16, 16))
        M[:4, :4] = A
        for k in range(3):
            M[4 * k : 4 * k + 4, 4 * k + 4 : 4 * k + 8] = np.eye(4)
        top = expm(M)[:4]
        return [top[:, 4 * j : 4 * j + 4] for j in range(4)]

    rows = ladder(L, 0.025, 11)
    for k in (0, 4, 11):
        h = 0.025 / 2**k
        E, p1, p2, p3 = phis(h * L)
        E_half, q1, _, _ = phis(h * L / 2)
        want = [L, E, E_half, h / 2 * q1, h * (p1 - 3 * p2 + 4 * p3), h * (2 * p2 - 4 * p3), h * (4 * p3 - p2)]
        want += [h * p1, h * p2]
        got = rows[k].reshape(9, 16)
        for name, w, g in zip(["L", "E", "E_half", "P_half", "F1", "F2", "F3", "G1", "G2"], want, got):
            assert np.max(np.abs(g - w.ravel(order="F"))) <= 1e-11 * np.max(np.abs(w)), (k, name)


def test_the_fast_tanh_of_the_compiled_code_matches_libm(tmp_path):
    """fast_tanh.h replaces tanh in the generated code: within 1e-13 relative of libm's tanh."""
    import ctypes
    import subprocess

    from wmrsab._runtime.compile import FAST_TANH, find_compiler

    src = tmp_path / "t.c"
    src.write_text("double probe(double x) { return tanh(x); }\n")
    lib = tmp_path / "t.so"
    subprocess.run([find_compiler(), "-O2", "-fPIC", "-shared", "-include", str(FAST_TANH), str(src), "-o", str(lib), "-lm"], check=True)  # fmt: skip
    probe = ctypes.CDLL(str(lib)).probe
    probe.restype, probe.argtypes = ctypes.c_double, [ctypes.c_double]
    rng = np.random.default_rng(0)
    xs = np.concatenate(
        [rng.uniform(-30, 30, 20000), rng.uniform(-0.02, 0.02, 20000), 10.0 ** rng.uniform(-300, 0, 2000)]
    )
    xs = np.concatenate([xs, -xs, [0.0, 0.01, -0.01, 1e300, -1e300, np.inf, -np.inf]])
    got = np.array([probe(float(x)) for x in xs])
    want = np.tanh(xs)
    assert np.all(np.abs(got - want) <= 1e-13 * np.abs(want) + 1e-300)
    assert np.isnan(probe(float("nan")))
