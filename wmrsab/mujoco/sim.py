"""The compiled controller against the MuJoCo plant (the paper's Simscape test, Figs 9-10).

Loop, per control period (2 ms by default; MuJoCo steps 1 ms):
  measure q = [x, y, theta] of O_p (theta unwrapped), h' = [v, w] from the chassis velocity, and
  h1 = the integral of v; evaluate the generated Kanayama law (22) and SAB law (63)/(65);
  hold the voltages U (plus the voltage disturbance (75)) for the period.
Per MuJoCo step: the armature currents L i' = U - R i - K_b phi'/r_g are advanced exactly for the
step with the wheel speeds frozen (L/R = 0.6 ms is shorter than the step), the wheel torques
K_m i / r_g drive the hinge joints, and the chassis disturbance (74) acts at O_p (friction (70) is
part of the model, see wmrsab/mujoco/model.py).
The controller's own states (h_d, z1, Theta_hat) are advanced by explicit Euler at the control rate.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab.errors import ScenarioError, WmrsabError
from wmrsab.result import INDEX_NAMES, WRAPPED_E2, Result, Status, wrapped_e2
from wmrsab.scenario import Scenario

CONTROL_PERIOD = 0.002

BLOWUP_VOLTS = 1e6  # a voltage demand no motor model should be fed: the loop has diverged


class MujocoUnavailable(WmrsabError):
    exit_code = 2


# the plant keys this back end models (model.py and the motor integration below); any
# other key of [robot], [motor] or [disturbance] set to a non-default value is refused
IMPLEMENTS = frozenset(
    [
        "robot.b",
        "robot.d",
        "robot.I_w",
        "robot.m_c",
        "robot.r_w",
        "robot.f_v",
        "robot.f_c",
        "motor.U_max",
        "motor.R_m",
        "motor.L_m",
        "motor.K_b",
        "motor.K_m",
        "motor.J_m",
        "motor.B_m",
        "motor.r_g",
        "disturbance.a1",
        "disturbance.b1",
        "disturbance.a2",
        "disturbance.b2",
        "disturbance.w",
    ]
)


def refuse_unmodelled(sc: Scenario) -> None:
    """The keys this plant does not model, and the analytic plant's settings, refused in one line."""
    from wmrsab.errors import ScenarioError
    from wmrsab.scenario import non_default, refuse_unmodelled_keys

    refuse_unmodelled_keys(sc, ("robot", "motor", "disturbance"), IMPLEMENTS, "the MuJoCo plant (--plant mujoco)")
    if sc.simulation.variant != "derived":
        raise ScenarioError("simulation.variant: the MuJoCo plant is the derived (physical) robot only")
    from wmrsab.scenario import STEP_KEYS

    integrator_keys = {"simulation.integrator", *(f"simulation.{k}" for keys in STEP_KEYS.values() for k in keys)}
    for name, value in non_default(sc, ("simulation",)):
        if name in integrator_keys:
            raise ScenarioError(
                f"{name} = {value}: the MuJoCo plant steps with its own control period; the integrator settings "
                "apply to the analytic plant only"
            )


def _mujoco():
    os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a display
    try:
        import mujoco
    except ImportError:
        raise MujocoUnavailable('the MuJoCo plant needs the mujoco package: pip install "wmrsab[mujoco]"') from None
    return mujoco


class _Controller:
    """Kanayama law + SAB law for one control step: one C call (wmrsab_control in _runtime/driver.c), or
    the CasADi VM functions when no compiler is available."""

    N_OUT = 13 + 20

    def __init__(self, p_kin: np.ndarray, p_sab: np.ndarray) -> None:
        import ctypes

        from wmrsab._runtime.compile import compiled_library
        from wmrsab._runtime.generated import load_model
        from wmrsab.errors import CompilerUnavailable

        self.p_kin, self.p_sab = np.ascontiguousarray(p_kin), np.ascontiguousarray(p_sab)
        self.out = np.zeros(self.N_OUT)
        self.bufs = {
            k: np.zeros(n)
            for k, n in (("q", 3), ("q_ref", 3), ("h", 2), ("hdot", 2), ("r", 4), ("z1", 2), ("h_d", 2), ("th", 20))
        }
        model = load_model()
        try:
            lib = ctypes.CDLL(str(compiled_library(model.root)))
            self._c = lib.wmrsab_control
            D = ctypes.POINTER(ctypes.c_double)
            self._c.argtypes = [D, D, D, D, D, D, ctypes.c_double, D, D, D, D, D]
            self._c.restype = ctypes.c_int
            ptr = lambda a: a.ctypes.data_as(D)
            b = self.bufs
            self._args = [ptr(b["q"]), ptr(b["q_ref"]), ptr(b["h"]), ptr(b["hdot"]), ptr(b["r"]), ptr(self.p_kin)]
            self._args2 = [ptr(b["z1"]), ptr(b["h_d"]), ptr(b["th"]), ptr(self.p_sab), ptr(self.out)]
            self.vm = None
        except CompilerUnavailable:
            import casadi as ca

            load = lambda n: ca.Function.load(str(model.root / "casadi" / f"{n}.casadi"))
            self.vm = (load("kinematic_law"), load("sab_law"))

    def __call__(self, t: float, **values: Any) -> np.ndarray:
        for k, v in values.items():
            self.bufs[k][:] = v
        if self.vm is None:
            if self._c(*self._args, t, *self._args2):
                raise WmrsabError("the generated controller failed to evaluate")
            return self.out
        b = self.bufs
        ep, hd_dot, hd_ddot = (
            np.asarray(a, float).ravel() for a in self.vm[0](b["q"], b["q_ref"], b["hdot"], b["r"], self.p_kin)
        )
        e, edot = b["h_d"] - b["h"], hd_dot - b["hdot"]
        U, th_dot, _ = (
            np.asarray(a, float).ravel() for a in self.vm[1](t, b["z1"], e, edot, hd_ddot, b["th"], self.p_sab)
        )
        self.out[:] = np.r_[ep, hd_dot, hd_ddot, e, edot, U, th_dot]
        return self.out


def _yaw(quat: np.ndarray) -> float:
    w, x, y, z = quat
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def run(
    sc: Scenario,
    control_period: float = CONTROL_PERIOD,
    frames_at: tuple[float, ...] = (),
    frame_dir: Path | None = None,
    open_loop: tuple[float, float] | None = None,
) -> Result:
    """One run over [0, T] on the MuJoCo plant; optional offscreen frames at the given times.
    open_loop: constant voltages instead of the controller (for the plant-to-plant check)."""
    refuse_unmodelled(sc)
    mujoco = _mujoco()
    from wmrsab.mujoco.model import TIMESTEP, mjcf
    from wmrsab.parameters import parameter_values

    sub = round(control_period / TIMESTEP)
    if sub < 1 or abs(sub * TIMESTEP - control_period) > 1e-12:
        raise WmrsabError(f"control period {control_period} must be a multiple of the MuJoCo step {TIMESTEP}")
    from wmrsab._runtime.generated import load_model

    model = load_model()
    spec = json.loads((model.root / "model.json").read_text())
    by_name = parameter_values(sc, model)
    p_kin = np.array([by_name[n] for n in spec["kin_params"]])
    p_sab = np.array([by_name[n] for n in spec["sab_params"]])
    control = _Controller(p_kin, p_sab)

    m = mujoco.MjModel.from_xml_string(mjcf(sc))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # positions of every body before the first step (frame at t = 0)
    jl, jr = m.joint("left").dofadr[0], m.joint("right").dofadr[0]
    mot, rob, dist, sim = sc.motor, sc.robot, sc.disturbance, sc.simulation
    decay = math.exp(-mot.R_m / mot.L_m * TIMESTEP)
    renderer = None
    frames: list[Path] = []

    i_arm = [0.0, 0.0]
    emf, torque_per_amp = mot.K_b / mot.r_g, mot.K_m / mot.r_g
    h_d = np.array([0.0, sc.initial.q[2]])
    z1 = np.zeros(2)
    th = np.zeros(20)
    h1, theta_prev, theta_unwrapped = 0.0, sc.initial.q[2], sc.initial.q[2]
    n_ctrl = round(sim.T / control_period)
    every_sample = sim.sample / control_period
    if abs(every_sample - round(every_sample)) > 1e-9 * every_sample:
        raise ScenarioError(
            f"simulation.sample: the MuJoCo plant samples at multiples of its control period {control_period:g} s, "
            f"got {sim.sample:g} s"
        )
    from wmrsab.reference import build, trajectory

    ref_q, ref_r = trajectory(sc, build(sc), control_period, n_ctrl)  # the scenario's reference, any shape
    camera = _fixed_camera(np.vstack([ref_q[:, :2], np.array(sc.initial.q[:2])[None, :]]))
    every = round(sim.sample / control_period)
    rows: list[list[float]] = []
    J = np.zeros(4)
    prev_rates: np.ndarray | None = None
    status, message, t_diverged = "ok", "completed", math.nan
    slip_window = 0.0
    for k in range(n_ctrl + 1):
        t = k * control_period
        yaw = _yaw(d.qpos[3:7])
        theta_unwrapped += (yaw - theta_prev + math.pi) % (2 * math.pi) - math.pi
        theta_prev = yaw
        x, y = float(d.qpos[0]), float(d.qpos[1])
        v = float(d.qvel[0] * math.cos(theta_unwrapped) + d.qvel[1] * math.sin(theta_unwrapped))
        w = float(d.qvel[5])
        q_ref, r_ref = ref_q[k], ref_r[k]
        q = [x, y, theta_unwrapped]
        out = control(t, q=q, q_ref=q_ref, h=(h1, theta_unwrapped), hdot=(v, w), r=r_ref, z1=z1, h_d=h_d, th=th)
        ep, hd_dot, e, edot, U, th_dot = (
            out[0:3],
            out[3:5].copy(),
            out[7:9],
            out[9:11],
            out[11:13].copy(),
            out[13:].copy(),
        )
        if open_loop is not None:
            U = np.array(open_loop, float)
        U_raw = U.copy()
        if sim.saturation:
            U = np.clip(U, -mot.U_max, mot.U_max)
        rates = np.array([ep[0] ** 2 + ep[1] ** 2, ep[2] ** 2, e @ e, edot @ edot])
        if prev_rates is not None:
            J += 0.5 * control_period * (rates + prev_rates)
        prev_rates = rates
        bad_qacc = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0  # MuJoCo reset the state
        if bad_qacc or not (
            # the demand, not the clipped voltage: with saturation on, a law whose states blow up
            # still applies only U_max (a run demanding 1.5e14 V was reported 'ok')
            np.all(np.isfinite(U_raw)) and np.max(np.abs(U_raw)) < BLOWUP_VOLTS and abs(x) < 1e3 and abs(y) < 1e3
        ):
            why = (
                "MuJoCo reported an unstable acceleration"
                if bad_qacc
                else f"|U| = {np.max(np.abs(U_raw)):.3g} V demanded"
            )
            status, message, t_diverged = "diverged", f"diverged at t = {t:.4g} s ({why})", t
            break
        if k % every == 0:
            # the largest slip since the previous sample: the series, its plot and max_slip_ratio agree
            rows.append([t, x, y, theta_unwrapped, *q_ref, *ep, *e, *edot, *U, *U_raw, *i_arm, v, w, h1, slip_window])
            slip_window = 0.0
        if renderer is None and frames_at and frame_dir is not None:
            renderer = _renderer(mujoco, m)
        if renderer is not None and any(abs(t - ft) < control_period / 2 for ft in frames_at):
            trail = [(row[1], row[2]) for row in rows[:: max(1, len(rows) // 200)]]
            frames.append(_frame(mujoco, renderer, d, frame_dir, t, camera, trail))  # type: ignore[arg-type]
        if k == n_ctrl:
            break
        tau_v = [a + bb * math.sin(dist.w * t) for a, bb in zip(dist.a2, dist.b2)]
        u = [float(U[0]) - tau_v[0], float(U[1]) - tau_v[1]]
        for j in range(sub):
            # armature currents exact over the step with the wheel speeds frozen
            for n, dof in ((0, jl), (1, jr)):
                i_ss = (u[n] - emf * d.qvel[dof]) / mot.R_m
                i_arm[n] = i_ss + (i_arm[n] - i_ss) * decay
                d.ctrl[n] = torque_per_amp * i_arm[n]
            # chassis disturbance (74) as a generalised force on the free joint: world-frame force
            # at O_p and yaw torque (friction (70) is the joint's damping and friction loss)
            sn = math.sin(dist.w * (t + j * TIMESTEP))
            d.qfrc_applied[0] = -(dist.a1[0] + dist.b1[0] * sn)
            d.qfrc_applied[1] = -(dist.a1[1] + dist.b1[1] * sn)
            d.qfrc_applied[5] = -(dist.a1[2] + dist.b1[2] * sn)
            mujoco.mj_step(m, d)
        # controller states (Euler at the control rate) and the travelled arc h1' = v
        h_d = h_d + control_period * hd_dot
        z1 = z1 + control_period * e
        th = th + control_period * th_dot
        v_new = float(d.qvel[0] * math.cos(theta_unwrapped) + d.qvel[1] * math.sin(theta_unwrapped))
        h1 += 0.5 * control_period * (v + v_new)
        wheel_v = rob.r_w * 0.5 * (d.qvel[jl] + d.qvel[jr])
        # wheel slip |r_w phi' - v| / |v| (undefined near standstill: 0 there)
        slip_now = abs(wheel_v - v_new) / abs(v_new) if abs(v_new) > 0.05 else 0.0
        slip_window = max(slip_window, slip_now)
    names = [
        "t",
        "x",
        "y",
        "theta",
        "x_ref",
        "y_ref",
        "theta_ref",
        "e_p1",
        "e_p2",
        "e_p3",
        "e1",
        "e2",
        "edot1",
        "edot2",
    ]
    names += ["U1", "U2", "U1_raw", "U2_raw", "i1", "i2", "v", "w", "h1", "slip_ratio"]
    arr = np.array(rows)
    series = {n: arr[:, j] for j, n in enumerate(names)}
    T_done = sim.T
    indices = (
        {f"e{j + 1}": float(J[j] / T_done) for j in range(4)}
        if status == "ok"
        else dict.fromkeys(INDEX_NAMES, float("nan"))
    )
    indices[WRAPPED_E2] = wrapped_e2(series["t"], series["e_p3"], T_done) if status == "ok" else float("nan")
    extra = {
        "max_slip_ratio": float(np.max(series["slip_ratio"])),
        "frames": [str(f) for f in frames],
        "mujoco": mujoco.__version__,
        "control_period": control_period,
        **({"t_diverged": t_diverged} if status != "ok" else {}),
    }
    t_series = series.pop("t")
    return Result(
        sc, t_series, series, Status(status), message, indices=dict(indices), plant="MuJoCo", engine="mujoco",
        extra=extra,
    )  # fmt: skip


def _renderer(mujoco, m):
    try:
        return mujoco.Renderer(m, 360, 480)
    except Exception as exc:  # noqa: BLE001  # any GL failure: frames are skipped, the run goes on
        import warnings

        warnings.warn(f"no offscreen rendering ({exc}); frames skipped", RuntimeWarning, stacklevel=2)
        return None


def _fixed_camera(points: np.ndarray) -> tuple[list[float], float]:
    """A camera that sees the whole reference path and the start: (look-at point, distance)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    return [float(centre[0]), float(centre[1]), 0.0], float(1.3 * max(hi - lo) + 1.0)


def _frame(mujoco, renderer, d, folder: Path, t: float, camera, trail) -> Path:
    """One offscreen frame from the fixed camera, the robot's trail so far drawn as blue dots."""
    from matplotlib.image import imsave

    cam = mujoco.MjvCamera()
    cam.lookat[:], cam.distance = camera
    cam.azimuth, cam.elevation = 90.0, -75.0
    renderer.update_scene(d, camera=cam)
    scene = renderer.scene
    for x, y in trail:
        if scene.ngeom >= scene.maxgeom:
            break
        mujoco.mjv_initGeom(
            scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([0.025, 0, 0]),
            np.array([x, y, 0.03]), np.eye(3).flatten(), np.array([0.1, 0.3, 0.9, 1.0], dtype=np.float32),
        )  # fmt: skip
        scene.ngeom += 1
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"frame_{t:06.1f}s.png"
    imsave(path, renderer.render())
    return path
