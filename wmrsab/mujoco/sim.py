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


SERIES = (
    "t", "x", "y", "theta", "x_ref", "y_ref", "theta_ref", "e_p1", "e_p2", "e_p3", "e1", "e2", "edot1", "edot2",
    "U1", "U2", "U1_raw", "U2_raw", "i1", "i2", "v", "w", "h1", "slip_ratio",
)  # fmt: skip


class _Plant:
    """MuJoCo's robot with the two DC motors beside it, and what the controller measures of it."""

    def __init__(self, mujoco, sc: Scenario, sub: int) -> None:
        from wmrsab.mujoco.model import TIMESTEP, mjcf

        self.mujoco, self.sub, self.dt = mujoco, sub, TIMESTEP
        self.m = mujoco.MjModel.from_xml_string(mjcf(sc))
        self.d = mujoco.MjData(self.m)
        mujoco.mj_forward(self.m, self.d)  # positions of every body before the first step (frame at t = 0)
        self.wheels = (self.m.joint("left").dofadr[0], self.m.joint("right").dofadr[0])
        mot = sc.motor
        self.motor, self.dist, self.r_w = mot, sc.disturbance, sc.robot.r_w
        self.decay = math.exp(-mot.R_m / mot.L_m * TIMESTEP)
        self.emf, self.torque_per_amp = mot.K_b / mot.r_g, mot.K_m / mot.r_g
        self.i_arm = [0.0, 0.0]
        self.theta_prev = self.theta = sc.initial.q[2]  # theta unwrapped

    def measure(self) -> tuple[float, float, float, float, float]:
        """x, y, theta (unwrapped), v, w of O_p."""
        d = self.d
        yaw = _yaw(d.qpos[3:7])
        self.theta += (yaw - self.theta_prev + math.pi) % (2 * math.pi) - math.pi
        self.theta_prev = yaw
        return float(d.qpos[0]), float(d.qpos[1]), self.theta, self.forward_speed(), float(d.qvel[5])

    def forward_speed(self) -> float:
        d = self.d
        return float(d.qvel[0] * math.cos(self.theta) + d.qvel[1] * math.sin(self.theta))

    def wheel_speed(self) -> float:
        jl, jr = self.wheels
        return self.r_w * 0.5 * (self.d.qvel[jl] + self.d.qvel[jr])

    def unstable(self) -> bool:
        return self.d.warning[self.mujoco.mjtWarning.mjWARN_BADQACC].number > 0  # MuJoCo reset the state

    def hold(self, U: np.ndarray, t: float) -> None:
        """U (and the voltage disturbance (75)) held over one control period of MuJoCo steps."""
        d, dist, mot = self.d, self.dist, self.motor
        tau_v = [a + bb * math.sin(dist.w * t) for a, bb in zip(dist.a2, dist.b2)]
        u = [float(U[0]) - tau_v[0], float(U[1]) - tau_v[1]]
        for j in range(self.sub):
            # armature currents exact over the step with the wheel speeds frozen
            for n, dof in enumerate(self.wheels):
                i_ss = (u[n] - self.emf * d.qvel[dof]) / mot.R_m
                self.i_arm[n] = i_ss + (self.i_arm[n] - i_ss) * self.decay
                d.ctrl[n] = self.torque_per_amp * self.i_arm[n]
            # chassis disturbance (74) as a generalised force on the free joint: world-frame force
            # at O_p and yaw torque (friction (70) is the joint's damping and friction loss)
            sn = math.sin(dist.w * (t + j * self.dt))
            d.qfrc_applied[0] = -(dist.a1[0] + dist.b1[0] * sn)
            d.qfrc_applied[1] = -(dist.a1[1] + dist.b1[1] * sn)
            d.qfrc_applied[5] = -(dist.a1[2] + dist.b1[2] * sn)
            self.mujoco.mj_step(self.m, d)


class _LawStates:
    """The controller's own states (h_d, z1, Theta_hat), Euler at the control rate, and the
    travelled arc h1 (trapezoidal in v)."""

    def __init__(self, sc: Scenario) -> None:
        self.h_d = np.array([0.0, sc.initial.q[2]])
        self.z1 = np.zeros(2)
        self.th = np.zeros(20)
        self.h1 = 0.0

    def advance(self, dt: float, hd_dot, e, th_dot, v: float, v_new: float) -> None:
        self.h_d = self.h_d + dt * hd_dot
        self.z1 = self.z1 + dt * e
        self.th = self.th + dt * th_dot
        self.h1 += 0.5 * dt * (v + v_new)


def _steps(sim: Any, control_period: float) -> tuple[int, int, int]:
    """MuJoCo steps per control period, control periods over T, control periods per sample."""
    from wmrsab.mujoco.model import TIMESTEP

    sub = round(control_period / TIMESTEP)
    if sub < 1 or abs(sub * TIMESTEP - control_period) > 1e-12:
        raise WmrsabError(f"control period {control_period} must be a multiple of the MuJoCo step {TIMESTEP}")
    every_sample = sim.sample / control_period
    if abs(every_sample - round(every_sample)) > 1e-9 * every_sample:
        raise ScenarioError(
            f"simulation.sample: the MuJoCo plant samples at multiples of its control period {control_period:g} s, "
            f"got {sim.sample:g} s"
        )
    return sub, round(sim.T / control_period), round(sim.sample / control_period)


def _controller(sc: Scenario) -> _Controller:
    from wmrsab._runtime.generated import load_model
    from wmrsab.parameters import parameter_values

    model = load_model()
    spec = json.loads((model.root / "model.json").read_text())
    by_name = parameter_values(sc, model)
    return _Controller(
        np.array([by_name[n] for n in spec["kin_params"]]), np.array([by_name[n] for n in spec["sab_params"]])
    )


def _divergence(U_raw: np.ndarray, x: float, y: float, unstable: bool) -> str | None:
    """Why the loop has diverged, or None. The demand, not the clipped voltage: with saturation on, a
    law whose states blow up still applies only U_max (a run demanding 1.5e14 V was reported 'ok')."""
    if unstable:
        return "MuJoCo reported an unstable acceleration"
    if not (np.all(np.isfinite(U_raw)) and np.max(np.abs(U_raw)) < BLOWUP_VOLTS and abs(x) < 1e3 and abs(y) < 1e3):
        return f"|U| = {np.max(np.abs(U_raw)):.3g} V demanded"
    return None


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
    from wmrsab.reference import build, trajectory

    sim, mot = sc.simulation, sc.motor
    sub, n_ctrl, every = _steps(sim, control_period)
    control = _controller(sc)
    plant, law = _Plant(mujoco, sc, sub), _LawStates(sc)
    ref_q, ref_r = trajectory(sc, build(sc), control_period, n_ctrl)  # the scenario's reference, any shape
    camera = _fixed_camera(np.vstack([ref_q[:, :2], np.array(sc.initial.q[:2])[None, :]]))
    renderer = None
    frames: list[Path] = []
    rows: list[list[float]] = []
    J = np.zeros(4)
    prev_rates: np.ndarray | None = None
    status, message, t_diverged = "ok", "completed", math.nan
    slip_window = 0.0
    for k in range(n_ctrl + 1):
        t = k * control_period
        x, y, theta, v, w = plant.measure()
        q_ref, r_ref = ref_q[k], ref_r[k]
        out = control(
            t, q=[x, y, theta], q_ref=q_ref, h=(law.h1, theta), hdot=(v, w), r=r_ref, z1=law.z1, h_d=law.h_d,
            th=law.th,
        )  # fmt: skip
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
        why = _divergence(U_raw, x, y, plant.unstable())
        if why is not None:
            status, message, t_diverged = "diverged", f"diverged at t = {t:.4g} s ({why})", t
            break
        if k % every == 0:
            # the largest slip since the previous sample: the series, its plot and max_slip_ratio agree
            rows.append([t, x, y, theta, *q_ref, *ep, *e, *edot, *U, *U_raw, *plant.i_arm, v, w, law.h1, slip_window])
            slip_window = 0.0
        if renderer is None and frames_at and frame_dir is not None:
            renderer = _renderer(mujoco, plant.m)
        if renderer is not None and any(abs(t - ft) < control_period / 2 for ft in frames_at):
            trail = [(row[1], row[2]) for row in rows[:: max(1, len(rows) // 200)]]
            frames.append(_frame(mujoco, renderer, plant.d, frame_dir, t, camera, trail))  # type: ignore[arg-type]
        if k == n_ctrl:
            break
        plant.hold(U, t)
        v_new = plant.forward_speed()  # with the heading measured at t, as h1 has always been
        law.advance(control_period, hd_dot, e, th_dot, v, v_new)
        # wheel slip |r_w phi' - v| / |v| (undefined near standstill: 0 there)
        slip_now = abs(plant.wheel_speed() - v_new) / abs(v_new) if abs(v_new) > 0.05 else 0.0
        slip_window = max(slip_window, slip_now)
    extra = {
        "frames": [str(f) for f in frames], "mujoco": mujoco.__version__, "control_period": control_period,
        **({"t_diverged": t_diverged} if status != "ok" else {}),
    }  # fmt: skip
    return _result(sc, np.array(rows), J, Status(status), message, extra)


def _result(sc: Scenario, rows: np.ndarray, J: np.ndarray, status: Status, message: str, extra: dict) -> Result:
    """The run's Result: the sampled series, the indices (77)-(80) from the trapezoidal integrals J."""
    series = {n: rows[:, j] for j, n in enumerate(SERIES)}
    T = sc.simulation.T
    ok = status == "ok"
    indices = {f"e{j + 1}": float(J[j] / T) for j in range(4)} if ok else dict.fromkeys(INDEX_NAMES, float("nan"))
    indices[WRAPPED_E2] = wrapped_e2(series["t"], series["e_p3"], T) if ok else float("nan")
    extra = {"max_slip_ratio": float(np.max(series["slip_ratio"])), **extra}
    t_series = series.pop("t")
    return Result(
        sc, t_series, series, status, message, indices=dict(indices), plant="MuJoCo", engine="mujoco", extra=extra
    )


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
