"""The MuJoCo plant: generated from the scenario, same open-loop speed, closed loop converges."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import wmrsab

mujoco = pytest.importorskip("mujoco")

from wmrsab.mujoco import sim as mujoco_sim
from wmrsab.mujoco.checks import open_loop_check
from wmrsab.mujoco.model import mjcf


@pytest.mark.parametrize("robot", [{}, {"m_c": 40.0, "I_w": 6.0, "d": 0.1, "b": 0.2, "r_w": 0.1}])
def test_model_mass_inertia_and_wheels_are_the_scenarios(robot):
    sc = wmrsab.paper_scenario(robot=robot)
    m = mujoco.MjModel.from_xml_string(mjcf(sc))
    r, mot = sc.robot, sc.motor
    ch = m.body("chassis")
    assert ch.mass[0] == pytest.approx(r.m_c)
    assert ch.inertia[2] == pytest.approx(r.I_w)  # yaw inertia about the centre of mass
    assert ch.ipos[0] == pytest.approx(r.d) and ch.ipos[1] == 0.0  # centre of mass d ahead of O_p
    for name, y in (("wheel_left", r.b), ("wheel_right", -r.b)):
        body = m.body(name)
        assert body.pos[1] == pytest.approx(y) and body.pos[0] == 0.0
        geom = m.geom(m.body_geomadr[body.id])
        assert geom.size[0] == pytest.approx(r.r_w)
    for j in ("left", "right"):
        assert m.joint(j).armature[0] == pytest.approx(mot.J_m / mot.r_g**2)
        assert m.joint(j).damping[0] == pytest.approx(mot.B_m / mot.r_g**2)
    assert m.joint("base").damping[0] == pytest.approx(r.f_v)


def test_open_loop_voltage_step_reaches_the_analytic_steady_speed():
    """Tolerance 0.2 %: the analytic plant rolls without slip; MuJoCo's soft contact creeps a little
    under the rolling torque (measured 0.03 %), and the wheel masses (0.1 kg) do not matter at steady speed."""
    ol = open_loop_check(wmrsab.paper_scenario())
    assert ol["mujoco_v"] == pytest.approx(ol["analytic_v"], rel=2e-3)


LOOPS = {
    "as demanded": ({}, None),  # saturation off, no current limit: U as demanded
    "current limit": ({"simulation": {"saturation": True, "current_limit": True}, "motor": {"I_max": 1.2}}, None),
    "delay, 5 ms": ({"controller": {"period": 0.005, "delay": 1}}, None),
    # the sensor model diverges in tens of ms on this plant (the slipping wheels' speeds are fed back),
    # so these compare a few updates and every peak up to the divergence
    "encoders, odometry": ({"controller": {"period": 0.002, "counts": 4096, "pose": "odometry"}}, None),
    "noise": ({"controller": {"period": 0.002, "noise_pose": [1e-3, 2e-3, 3e-3], "noise_speed": [0.01, 0.02]}}, None),
    "open loop": ({}, (3.0, 2.0)),
}


@pytest.mark.parametrize("name", list(LOOPS))
def test_the_compiled_loop_is_the_python_loop_step_for_step(monkeypatch, name):
    """loop.c and hold.c (where they build) give the run of the Python loop bit for bit: every series,
    index, dense peak, message and frame (the current limit binds in the second case), also with
    the Python loop calling hold.c (an exported controller's way)."""
    from wmrsab.mujoco import stepper

    if stepper.library(mujoco.__file__, mujoco.__version__) is None:
        pytest.skip("hold.c does not build here (the Python loop runs)")
    changes, open_loop = LOOPS[name]
    sc = wmrsab.with_changes(wmrsab.paper_scenario(simulation={"T": 3.0}, initial={"q": [1.0, -1.0, 1.0]}), changes)
    drawn: list[tuple[int, float, int]] = []
    monkeypatch.setattr(mujoco_sim, "_renderer", lambda mujoco, m: object())  # frames without GL: what is drawn when
    monkeypatch.setattr(
        mujoco_sim, "_frame", lambda mj, r, d, folder, t, cam, trail: drawn.append((t, d.time, len(trail))) or folder
    )

    def run():
        drawn.clear()
        r = mujoco_sim.run(sc, frames_at=(0.0, 0.5, 1.0), frame_dir=Path("unused"), open_loop=open_loop)
        return r, list(drawn)

    fast, fast_frames = run()
    with monkeypatch.context() as m:
        m.setattr(mujoco_sim.Loop, "compiled", lambda self, frames, frame: None)
        runs = [run()]
    monkeypatch.setenv("WMRSAB_MUJOCO_PYTHON", "1")
    runs.append(run())
    assert fast.extra["loop"] == "compiled" and [r.extra["loop"] for r, _ in runs] == ["python", "python"]
    for slow, slow_frames in runs:
        assert fast.status == slow.status and fast.message == slow.message
        assert np.array_equal(fast.to_pandas().to_numpy(), slow.to_pandas().to_numpy())
        assert json.dumps(fast.indices) == json.dumps(slow.indices)  # NaN where diverged
        assert fast.extra["dense"] == slow.extra["dense"] and fast_frames == slow_frames
    if fast.status == "ok":
        assert [t for t, _, _ in fast_frames] == [0.0, 0.5, 1.0]
    if name == "current limit":
        assert fast.extra["dense"]["peak_abs_I"] == pytest.approx(1.2, rel=1e-6)


@pytest.mark.slow(reason="100 s on both plants")
def test_closed_loop_converges_from_the_main_start_and_matches_the_analytic_run():
    sc = wmrsab.paper_scenario()
    r = mujoco_sim.run(sc)
    assert r.status == "ok"
    late = r.t > 80
    assert np.max(np.hypot(r["e_p1"], r["e_p2"])[late]) < 0.05
    assert np.max(np.abs(r["e_p3"][late])) < 0.05
    a = wmrsab.simulate(sc)
    for k in ("e1", "e2"):
        assert r.indices[k] == pytest.approx(a.indices[k], rel=0.01)


@pytest.mark.slow(reason="100 s on both plants")
def test_at_the_same_period_the_analytic_and_mujoco_loops_agree_within_what_the_3d_plant_explains():
    """Both plants run the same discrete step every 2 ms from the main start. Measured: e1 and e2
    agree to 7e-5 and 4e-5; e3 and e4 (the task errors h_d - h and their rate) differ by 0.9 % and
    9 %, because the start-up wheel slip (ratio 5.8) and the soft contact make the chassis motion
    differ from the rolling the analytic plant assumes, and e4 integrates the rate of that difference."""
    sc = wmrsab.paper_scenario(controller={"period": 0.002})
    mj, an = mujoco_sim.run(sc), wmrsab.simulate(sc)
    assert mj.status == an.status == "ok"
    rel = {k: abs(mj.indices[k] / an.indices[k] - 1) for k in ("e1", "e2", "e3", "e4")}
    assert rel["e1"] < 1e-3 and rel["e2"] < 1e-3, rel
    assert rel["e3"] < 0.03 and rel["e4"] < 0.2, rel
    assert mj.extra["max_slip_ratio"] > 1  # the cause named above is there


def test_without_mujoco_the_command_says_how_to_get_it(tmp_path):
    code = "import sys; sys.modules['mujoco'] = None; from wmrsab.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.run(
        [sys.executable, "-c", code, "simulate", "--plant", "mujoco", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert 'pip install "wmrsab[mujoco]"' in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.smoke
def test_simulate_plant_mujoco_writes_indices_and_figures(tmp_path):
    f = tmp_path / "short.toml"
    f.write_text("[simulation]\nT = 5.0\n")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "wmrsab.cli",
            "simulate",
            "--plant",
            "mujoco",
            "--scenario",
            str(f),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads((tmp_path / "o" / "indices.json").read_text())
    assert data["plant"] == "mujoco" and set(data["indices"]) == {"e1", "e2", "e3", "e4", "e2_wrapped"}
    assert {p.name for p in (tmp_path / "o").glob("*.png")} >= {"fig4_path.png", "fig7_voltages.png"}


def test_the_far_start_that_slips_diverges_at_both_control_periods():
    """The report's claim: from [4, -3, pi/2] the law asks for 205 V; on MuJoCo the wheels slip and
    the loop diverges, and a finer control period does not change that."""
    sc = wmrsab.paper_scenario(ic=(4.0, -3.0, np.pi / 2), simulation={"T": 10.0})
    for period in (0.002, 0.001):
        assert mujoco_sim.run(sc, control_period=period).status == "diverged"
    assert wmrsab.simulate(sc).status == "ok"


@pytest.mark.parametrize("sim", [{"rtol": 1e-5}, {"integrator": "fixed"}, {"integrator": "fixed", "h": 0.025}])
def test_integrator_settings_are_refused_not_ignored(sim):
    from wmrsab.errors import ScenarioError

    with pytest.raises(ScenarioError, match=r"the MuJoCo plant steps with its own control period"):
        mujoco_sim.refuse_unmodelled(wmrsab.paper_scenario(simulation=sim))


def test_a_demand_that_blows_up_under_saturation_is_diverged():
    """Clipped at U_max the applied voltage stays finite while the law's demand runs away: these
    gains (a two-objective tune's lowest-e1 point) demand 1e6 V by 8.3 s on the sampled loop.
    The check once looked at the applied voltage and called the run 'ok'."""
    sc = wmrsab.paper_scenario(
        gains={"k1": 1.13249, "k3": 28.7207, "ka": 0.0667936, "kb": 2.03346, "kc": 0.775064},
        simulation={"saturation": True, "T": 20.0},
    )
    r = mujoco_sim.run(sc)
    assert r.status == "diverged" and "demanded" in r.message


@pytest.mark.parametrize("vm", [False, True])
def test_the_discrete_controller_gives_the_loop_s_outputs_at_the_loop_s_state(vm, monkeypatch):
    """The controller step the MuJoCo plant calls (one C call, or the VM without a compiler), fed
    the analytic loop's own states at its samples, returns the loop's own U, U_raw and errors, and
    advances its states by forward Euler of the loop's rates."""
    import numpy as np

    import wmrsab
    from wmrsab._runtime.controller import DiscreteController
    from wmrsab._runtime.generated import load_model
    from wmrsab.parameters import parameter_vector

    sc = wmrsab.paper_scenario(simulation={"T": 10.0})
    r, model = wmrsab.simulate(sc), load_model()
    if vm:
        from wmrsab._runtime import compile as comp
        from wmrsab.errors import CompilerUnavailable

        def no_compiler(_root):
            raise CompilerUnavailable("test: no compiler")

        monkeypatch.setattr(comp, "compiled_library", no_compiler)
    ctl = DiscreteController(parameter_vector(sc, model))
    assert (ctl._vm is not None) == vm
    column = {n: ("h1" if n == "h1_odo" else n) for n in ctl.state_names}
    for k in range(5, len(r.t) - 1, 17):  # samples across the run, past t = 0
        xc = np.array([r[column[n]][k] for n in ctl.state_names])
        m = np.array([r[n][k] for n in ctl.measured])
        q_ref = np.array([r[n][k] for n in ctl.reference])
        y, nxt = ctl.step(float(r.t[k]), xc, m, q_ref, np.zeros(6), 1e-3)  # the circle: no path data
        want = np.array([r[n][k] for n in ctl.outputs])
        np.testing.assert_allclose(y, want, rtol=1e-9, atol=1e-9, err_msg=f"t = {r.t[k]}")
        # forward Euler of the loop's rates: h_d' = the law's hd_dot, z1' = e, h1' = v (Theta_hat':
        # the gate's row in VERIFICATION.md)
        rate = dict(zip(ctl.state_names, (nxt - xc) / 1e-3))
        got = [rate["h_d1"], rate["h_d2"], rate["z1_1"], rate["z1_2"], rate["h1_odo"]]
        want = [r[n][k] for n in ("hd_dot1", "hd_dot2", "e1", "e2", "v")]
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9, err_msg=f"t = {r.t[k]}")
