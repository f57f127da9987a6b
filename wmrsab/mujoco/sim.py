"""The compiled controller against the MuJoCo plant (the paper's Simscape test, Figs 9-10).

Loop, per control period (2 ms by default; MuJoCo steps 1 ms):
  measure q = [x, y, theta] of O_p (theta unwrapped) and h' = [v, w] from the chassis velocity;
  call the generated discrete controller (derive/sampled.py: the Kanayama law (22) and the SAB law
  (63)/(65), its states h_d, z1, Theta_hat and the odometry arc h1 advanced by forward Euler), with
  q_ref(t_k) from the scenario's trajectory; hold the voltages U (plus the voltage disturbance (75))
  for the period.
Per MuJoCo step: the armature currents L i' = U - R i - K_b phi'/r_g are advanced exactly for the
step with the wheel speeds frozen (L/R = 0.6 ms is shorter than the step), the wheel torques
K_m i / r_g drive the hinge joints, and the chassis disturbance (74) acts at O_p (friction (70) is
part of the model, see wmrsab/mujoco/model.py).
The loop runs in C (loop.c and hold.c, built against the MuJoCo package) where it builds; the
Python loop (Loop.python, _Plant.hold_python) is its reference and its fallback.
"""

from __future__ import annotations

import ctypes
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab._runtime.engine import _ptr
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
        "robot.x_castor",
        "robot.h_c",
        "ground.mu",
        "ground.g",
        "motor.U_max",
        "motor.I_max",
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

    refuse_unmodelled_keys(
        sc, ("robot", "ground", "motor", "disturbance"), IMPLEMENTS, "the MuJoCo plant (--plant mujoco)"
    )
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


def _yaw(quat: np.ndarray) -> float:
    w, x, y, z = quat
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


SERIES = (
    "t", "x", "y", "theta", "x_ref", "y_ref", "theta_ref", "e_p1", "e_p2", "e_p3", "e1", "e2", "edot1", "edot2",
    "U1", "U2", "U1_raw", "U2_raw", "i1", "i2", "v", "w", "h1", "slip_ratio", "N1", "N2", "mu_used",
)  # fmt: skip


class _Plant:
    """MuJoCo's robot with the two DC motors beside it, and what the controller measures of it."""

    def __init__(self, mujoco, sc: Scenario, sub: int) -> None:
        from wmrsab.mujoco.model import TIMESTEP, mjcf

        self.mujoco, self.sub, self.dt = mujoco, sub, TIMESTEP
        self.m = mujoco.MjModel.from_xml_string(mjcf(sc))
        self.d = mujoco.MjData(self.m)
        self.wheels = (self.m.joint("left").dofadr[0], self.m.joint("right").dofadr[0])
        self.settle()
        mujoco.mj_forward(self.m, self.d)  # positions of every body before the first step (frame at t = 0)
        mot = sc.motor
        self.motor, self.dist, self.r_w = mot, sc.disturbance, sc.robot.r_w
        self.decay = math.exp(-mot.R_m / mot.L_m * TIMESTEP)
        self.emf, self.torque_per_amp = mot.K_b / mot.r_g, mot.K_m / mot.r_g
        self.i_arm = [0.0, 0.0]
        self.current_limit, self.saturation = sc.simulation.current_limit, sc.simulation.saturation
        self.theta_prev = self.theta = sc.initial.q[2]  # theta unwrapped
        self.wheel_geoms = tuple(int(self.m.body(f"wheel_{n}").geomadr[0]) for n in ("left", "right"))
        self.ground = int(self.m.geom("ground").id)
        self.peak_I = 0.0
        self.peak_mu_used = 0.0  # the largest |tangential| / normal of a wheel contact, every step
        self.mu_window = 0.0  # the same since the previous output sample
        self._force = np.zeros(6)
        self.contacts = self.wheel_contacts()  # as of the last step (watch), read by the samples
        self.fast = _fast_hold(mujoco, self, sc)  # hold.c, or None: the Python loop below

    def wheel_contacts(self) -> np.ndarray:
        """[[normal, |tangential|], ...] of the ground's force on the left and right wheel now (0 if
        none): each wheel's contact points summed as world-frame vectors (a cylinder on a plane
        touches at more than one point, whose lateral parts may oppose)."""
        total = np.zeros((2, 3))
        d = self.d
        if d.ncon:
            # the contact list's arrays, read once: indexing d.contact[c] builds a struct per contact,
            # which was half of a MuJoCo run's time
            con = d.contact
            geom1, geom2, frames = con.geom1.tolist(), con.geom2.tolist(), con.frame
            for c, pair in enumerate(zip(geom1, geom2)):
                if self.ground not in pair:
                    continue
                for n, geom in enumerate(self.wheel_geoms):
                    if geom in pair:
                        self.mujoco.mj_contactForce(self.m, d, c, self._force)
                        world = frames[c].reshape(3, 3).T @ self._force[:3]  # the force on geom2, world frame
                        total[n] += world if pair[1] == geom else -world
        return np.column_stack((total[:, 2], np.hypot(total[:, 0], total[:, 1])))

    def watch(self) -> None:
        """The dense peaks after one MuJoCo step: |i| and the friction the wheel contacts use."""
        self.peak_I = max(self.peak_I, abs(self.i_arm[0]), abs(self.i_arm[1]))
        self.contacts = self.wheel_contacts()
        for normal, tangential in self.contacts.tolist():
            if normal > 0:
                self.mu_window = max(self.mu_window, tangential / normal)
        self.peak_mu_used = max(self.peak_mu_used, self.mu_window)

    def settle(self, steps: int = 300) -> None:
        """Let the robot sink into its soft contacts at rest before t = 0: placed touching, it would
        otherwise land and pitch onto the castor in the first steps, its wheels sliding (mu used 1).
        The plane motion is held: x, y, yaw and the wheels are reset after every step."""
        d, qpos0 = self.d, self.d.qpos.copy()
        plane = [0, 1, 5, *self.wheels]  # the free joint's x, y, yaw velocities and the wheel speeds
        heading = _yaw(qpos0[3:7])
        for _ in range(steps):
            self.mujoco.mj_step(self.m, d)
            d.qvel[plane] = 0.0
            d.qpos[:2] = qpos0[:2]
            d.qpos[7:] = qpos0[7:]
            q = d.qpos[3:7].copy()  # keep pitch and roll, restore the heading
            half = (heading - _yaw(q)) / 2
            dq = np.array([math.cos(half), 0.0, 0.0, math.sin(half)])
            d.qpos[3:7] = np.array([  # dq * q: a turn about the world z axis
                dq[0] * q[0] - dq[3] * q[3], dq[0] * q[1] - dq[3] * q[2],
                dq[0] * q[2] + dq[3] * q[1], dq[0] * q[3] + dq[3] * q[0],
            ])  # fmt: skip
        d.time = 0.0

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

    def encoders(self) -> tuple[np.ndarray, np.ndarray]:
        """The wheel angles and speeds (1 = left, 2 = right): what the encoders see, slip included."""
        m, d = self.m, self.d
        angles = np.array([d.qpos[m.joint(n).qposadr[0]] for n in ("left", "right")])
        return angles, np.array([d.qvel[dof] for dof in self.wheels])

    def wheel_speed(self) -> float:
        jl, jr = self.wheels
        return self.r_w * 0.5 * (self.d.qvel[jl] + self.d.qvel[jr])

    def unstable(self) -> bool:
        return self.d.warning[self.mujoco.mjtWarning.mjWARN_BADQACC].number > 0  # MuJoCo reset the state

    def applied(self, U: float, E: float) -> float:
        """The drive's voltage for the controller's U against E (back-EMF and (75)): with
        simulation.current_limit, clipped to E +- R I_max, then at U_max (derive/closed_loop.drive)."""
        if not self.current_limit:
            return U
        mot = self.motor
        U = min(max(U, E - mot.R_m * mot.I_max), E + mot.R_m * mot.I_max)
        return min(max(U, -mot.U_max), mot.U_max) if self.saturation else U

    def hold(self, U: np.ndarray, t: float) -> None:
        """U (and the voltage disturbance (75)) held over one control period of MuJoCo steps."""
        dist = self.dist
        tau_v = [a + bb * math.sin(dist.w * t) for a, bb in zip(dist.a2, dist.b2)]
        if self.fast is None:
            self.hold_python(U, tau_v, t)
            return
        lib, cfg, st, u, tv = self.fast
        st.mu_window = self.mu_window  # the run resets it at every sample
        u[0], u[1] = float(U[0]), float(U[1])
        tv[0], tv[1] = tau_v
        lib.wmrsab_mujoco_hold(self.m._address, self.d._address, cfg, st, u, tv, t)
        self.i_arm = [st.i_arm[0], st.i_arm[1]]
        self.peak_I, self.mu_window, self.peak_mu_used = st.peak_I, st.mu_window, st.peak_mu_used
        self.contacts = np.array(st.contacts).reshape(2, 2)

    def hold_python(self, U: np.ndarray, tau_v: list[float], t: float) -> None:
        """hold's MuJoCo steps in Python (the reference of hold.c, which runs them where it builds)."""
        d, dist, mot = self.d, self.dist, self.motor
        for j in range(self.sub):
            # armature currents exact over the step with the wheel speeds frozen
            for n, dof in enumerate(self.wheels):
                emf = self.emf * d.qvel[dof]
                i_ss = (self.applied(float(U[n]), emf + tau_v[n]) - tau_v[n] - emf) / mot.R_m
                self.i_arm[n] = i_ss + (self.i_arm[n] - i_ss) * self.decay
                d.ctrl[n] = self.torque_per_amp * self.i_arm[n]
            # chassis disturbance (74) as a generalised force on the free joint: world-frame force
            # at O_p and yaw torque (friction (70) is the joint's damping and friction loss)
            sn = math.sin(dist.w * (t + j * self.dt))
            d.qfrc_applied[0] = -(dist.a1[0] + dist.b1[0] * sn)
            d.qfrc_applied[1] = -(dist.a1[1] + dist.b1[1] * sn)
            d.qfrc_applied[5] = -(dist.a1[2] + dist.b1[2] * sn)
            self.mujoco.mj_step(self.m, d)
            self.watch()


def _fast_hold(mujoco, plant: _Plant, sc: Scenario):
    """hold.c's library with the plant's constants and a state it advances, or None where it does not
    build (WMRSAB_MUJOCO_PYTHON=1 asks for the Python loop)."""
    from wmrsab.mujoco import stepper

    if os.environ.get("WMRSAB_MUJOCO_PYTHON") == "1":
        return None
    lib = stepper.library(mujoco.__file__, mujoco.__version__)
    if lib is None:
        return None
    mot, dist = plant.motor, plant.dist
    cfg = stepper.Config(
        decay=plant.decay, emf=plant.emf, torque_per_amp=plant.torque_per_amp, R_m=mot.R_m, I_max=mot.I_max,
        U_max=mot.U_max, dt=plant.dt, w=dist.w, a1=(ctypes.c_double * 3)(*dist.a1), b1=(ctypes.c_double * 3)(*dist.b1),
        current_limit=int(plant.current_limit), saturation=int(plant.saturation), sub=plant.sub,
        dof=(ctypes.c_int * 2)(*plant.wheels), wheel_geom=(ctypes.c_int * 2)(*plant.wheel_geoms), ground=plant.ground,
    )  # fmt: skip
    state = stepper.State(peak_I=plant.peak_I, mu_window=plant.mu_window, peak_mu_used=plant.peak_mu_used)
    state.i_arm[0], state.i_arm[1] = plant.i_arm
    state.contacts[:] = plant.contacts.ravel().tolist()  # [normal, |tangential|] left, then right
    return lib, cfg, state, (ctypes.c_double * 2)(), (ctypes.c_double * 2)()


def _steps(sim: Any, control_period: float) -> tuple[int, int, int]:
    """MuJoCo steps per control period, control periods over T, control periods per sample."""
    from wmrsab.mujoco.model import TIMESTEP

    sub = round(control_period / TIMESTEP)
    if sub < 1 or abs(sub * TIMESTEP - control_period) > 1e-12:
        raise ScenarioError(
            f"controller.period: the MuJoCo plant steps {TIMESTEP:g} s, so its control period must be a multiple "
            f"of that, got {control_period:g} s"
        )
    every_sample = sim.sample / control_period
    if abs(every_sample - round(every_sample)) > 1e-9 * every_sample:
        raise ScenarioError(
            f"simulation.sample: the MuJoCo plant samples at multiples of its control period {control_period:g} s, "
            f"got {sim.sample:g} s"
        )
    return sub, round(sim.T / control_period), round(sim.sample / control_period)


def _controller(pl: Any, exported: Path | None = None) -> tuple[Any, np.ndarray]:
    """The discrete controller (derive/sampled.py) with the scenario's parameters, and its state at
    t = 0 (that of the analytic loop: h_d(0) = h(0), z1 = 0, Theta_hat = 0); or, exported: the
    C of a `wmrsab export` folder, built and called per period (software in the loop)."""
    from wmrsab._runtime.controller import DiscreteController

    if exported is not None:
        from wmrsab.exported import ExportedController

        control: Any = ExportedController(exported, pl.p, pl.reference)
    else:
        control = DiscreteController(pl.p, pl.reference)
    return control, control.initial_state(pl.x0_by_name)


def _reference_path(pl: Any, points: int = 400) -> np.ndarray:
    """[x, y] of the reference generator at `points` times over [0, T] (a separate generator)."""
    from wmrsab._runtime.controller import ReferenceGenerator

    gen = ReferenceGenerator(pl.p, pl.reference)
    return gen.along(np.linspace(0.0, pl.scenario.simulation.T, points))[:, :2]


def _sensor(sc: Scenario, n_ctrl: int, T_c: float):
    """The sensor model of the scenario's [controller] on the MuJoCo wheels, or None (exact states)."""
    from wmrsab._runtime.controller import Sensor
    from wmrsab.sampled import sensor_noise, sensor_settings

    settings = sensor_settings(sc)
    return None if settings is None else Sensor(settings, sensor_noise(sc, n_ctrl), T_c)


def _peak(values: list[float]) -> float:
    """max |v| over values, NaN if any is NaN (as np.max): per update, in Python floats (numpy's
    reductions on two numbers were a sixth of a MuJoCo run)."""
    return math.nan if any(map(math.isnan, values)) else max(abs(v) for v in values)


def _divergence(U_raw: list[float], peak: float, x: float, y: float, unstable: bool) -> str | None:
    """Why the loop has diverged, or None; peak: max |U_raw|. The demand, not the clipped voltage: with
    saturation on, a law whose states blow up still applies only U_max (a run demanding 1.5e14 V was
    reported 'ok')."""
    if unstable:
        return "MuJoCo reported an unstable acceleration"
    if not (all(map(math.isfinite, U_raw)) and peak < BLOWUP_VOLTS and abs(x) < 1e3 and abs(y) < 1e3):
        return f"|U| = {peak:.3g} V demanded"
    return None


@dataclass
class _Loop:
    """What the loop over the updates leaves, in the Python loop and in loop.c alike."""

    rows: np.ndarray  # the sample rows, SERIES' columns
    J: np.ndarray  # the trapezoidal integrals of the indices (77)-(80)
    demand: np.ndarray  # peak |U_raw|, peak |U| over the updates, time the demand spent above U_max
    status: str = "ok"
    message: str = "completed"
    t_diverged: float = math.nan
    compiled: bool = False  # loop.c ran it (else the Python loop)


def run(
    sc: Scenario,
    control_period: float = CONTROL_PERIOD,
    frames_at: tuple[float, ...] = (),
    frame_dir: Path | None = None,
    open_loop: tuple[float, float] | None = None,
    controller: Path | None = None,
    planned: Any = None,
) -> Result:
    """One run over [0, T] on the MuJoCo plant (the 3D robot of docs/modelling.md: wheel contacts that
    slip where the ground cannot hold them), the controller sampled; optional offscreen frames.

    Args:
        sc: the scenario (the keys of Table 1, Table 2, (70), (74) and (75); another key set to a
            non-default value is refused).
        control_period: s, a multiple of MuJoCo's 1 ms step (the scenario's `controller.period` wins).
        frames_at: times at which to render a frame (PNG into frame_dir).
        frame_dir: where the frames go.
        open_loop: (U1, U2) held constant instead of the controller.
        controller: a `wmrsab export` folder whose C runs in the loop.
        planned: the `RunPlan` of sc, when the caller has made it (`wmrsab.plan.plan(sc)`).

    Returns:
        The run's `Result` (`extra` holds the slip ratio's peak and which loop ran).

    Raises:
        MujocoUnavailable: the mujoco package is not installed (`pip install "wmrsab[mujoco]"`).
        ScenarioError: a key the MuJoCo plant does not model.

    Example:
        >>> r = run(wmrsab.paper_scenario(simulation={"T": 10.0}))  # doctest: +SKIP
        >>> r.plant  # doctest: +SKIP
        'MuJoCo'

    open_loop: constant voltages instead of the controller (for the plant-to-plant check);
    controller: a `wmrsab export` folder whose C runs in the loop instead of the built-in step. The
    scenario's controller.period, when set, replaces control_period; controller.delay holds each
    U one period longer, as on the analytic plant. The loop runs in C (loop.c) where it builds and
    the controller is the built-in compiled step; else in Python, the same operations."""
    refuse_unmodelled(sc)
    control_period = sc.controller.period or control_period
    mujoco = _mujoco()
    from wmrsab.plan import plan

    sim = sc.simulation
    sub, n_ctrl, every = _steps(sim, control_period)
    pl = planned if planned is not None else plan(sc)
    ref = pl.reference
    control, xc = _controller(pl, controller)
    plant = _Plant(mujoco, sc, sub)
    seen = _reference_path(pl)  # for the camera: where the reference goes
    camera = _fixed_camera(np.vstack([seen, np.array(sc.initial.q[:2])[None, :]]))
    frames: list[Path] = []
    renderer = _renderer(mujoco, plant.m) if frames_at and frame_dir is not None else None
    at = _frame_updates(frames_at, control_period, n_ctrl) if renderer is not None else set()

    def frame(k: int, rows: Any) -> None:  # the robot now, its trail so far as blue dots
        trail = [(row[1], row[2]) for row in rows[:: max(1, len(rows) // 200)]]
        frames.append(_frame(mujoco, renderer, plant.d, frame_dir, k * control_period, camera, trail))  # type: ignore[arg-type]

    loop = Loop(plant, control, xc, _sensor(sc, n_ctrl, control_period), sc, control_period, n_ctrl, every, open_loop)
    done = loop.compiled(at, frame) if plant.fast is not None else None
    done = done or loop.python(at, frame)
    dense = {  # the peaks at every update (U) and every MuJoCo step (i, the friction the wheels use)
        "peak_abs_U": float(done.demand[0]), "peak_abs_U_applied": float(done.demand[1]),
        "time_above_U_max": float(done.demand[2]), "peak_abs_I": float(plant.peak_I), "peak_mu_used": float(plant.peak_mu_used),
    }  # fmt: skip
    extra = {
        "frames": [str(f) for f in frames], "mujoco": mujoco.__version__, "control_period": control_period,
        "loop": "compiled" if done.compiled else "python",
        **({"t_diverged": done.t_diverged} if done.status != "ok" else {}), "dense": dense,
        **({"controller_folder": str(controller)} if controller is not None else {}),
    }  # fmt: skip
    r = _result(sc, done.rows, done.J, Status(done.status), done.message, extra)
    r.plan, r.reference = pl, ref
    return r


def _frame_updates(frames_at: tuple[float, ...], period: float, n_ctrl: int) -> set[int]:
    """The updates nearest the frame times (within half a period)."""
    near = {k for ft in frames_at for k in (math.floor(ft / period), math.ceil(ft / period))}
    return {k for k in near if 0 <= k <= n_ctrl and any(abs(k * period - ft) < period / 2 for ft in frames_at)}


def _row_count(n_ctrl: int, every: int) -> int:
    return n_ctrl // every + 2  # every sample, and a run diverged at once keeps its start


class Loop:
    """The updates k = 0 .. n_ctrl of one run: in Python (the reference) or in loop.c."""

    def __init__(self, plant, control, xc, sensor, sc: Scenario, period: float, n_ctrl: int, every: int, open_loop):
        self.plant, self.control, self.xc, self.sensor, self.sc = plant, control, xc, sensor, sc
        self.period, self.n_ctrl, self.every, self.open_loop = period, n_ctrl, every, open_loop
        out_at = {n: i for i, n in enumerate(control.outputs)}
        self.U_at, self.raw_at = [out_at["U1"], out_at["U2"]], [out_at["U1_raw"], out_at["U2_raw"]]
        self.ep_at, self.e_at = [out_at[f"e_p{i}"] for i in (1, 2, 3)], [out_at["e1"], out_at["e2"]]
        self.edot_at, self.arc = [out_at["edot1"], out_at["edot2"]], control.state_names.index("h1_odo")

    def python(self, frames: set[int], frame) -> _Loop:
        plant, control, sc, period, n_ctrl = self.plant, self.control, self.sc, self.period, self.n_ctrl
        xc, sensor = self.xc, self.sensor
        rows: list[list[float]] = []
        J = np.zeros(4)
        prev_rates: np.ndarray | None = None
        done = _Loop(np.zeros((0, len(SERIES))), J, np.zeros(3))
        slip_window = 0.0
        held = np.zeros(2)
        demand = done.demand
        for k in range(n_ctrl + 1):
            t = k * period
            x, y, theta, v, w = plant.measure()
            m = (
                np.array([x, y, theta, v, w])
                if sensor is None
                else sensor(k, np.array([x, y, theta]), *plant.encoders())
            )
            out, xc_next, q_ref = control.update(t, xc, m, period)  # the controller's own q_ref(t_k)
            ep, e, edot = out[self.ep_at].tolist(), out[self.e_at].tolist(), out[self.edot_at].tolist()
            U, U_raw = out[self.U_at], out[self.raw_at]
            if self.open_loop is not None:
                U = U_raw = np.array(self.open_loop, float)
            # products, not powers or dot products: loop.c's operations
            rates = np.array([ep[0] * ep[0] + ep[1] * ep[1], ep[2] * ep[2], e[0] * e[0] + e[1] * e[1],
                              edot[0] * edot[0] + edot[1] * edot[1]])  # fmt: skip
            if prev_rates is not None:
                J += 0.5 * period * (rates + prev_rates)
            prev_rates = rates
            raw = U_raw.tolist()
            peak_raw, peak_applied = _peak(raw), _peak(U.tolist())
            demand[:2] = np.maximum(demand[:2], [peak_raw, peak_applied])
            if k < n_ctrl and peak_raw > sc.motor.U_max:
                demand[2] += period
            why = _divergence(raw, peak_raw, x, y, plant.unstable())
            if why is not None:
                done.status, done.message, done.t_diverged = "diverged", f"diverged at t = {t:.4g} s ({why})", t
            if k % self.every == 0 or (why is not None and not rows):  # a run diverged at once keeps its start
                # the largest slip since the previous sample: the series, its plot and max_slip_ratio agree
                rows.append([t, x, y, theta, *q_ref, *ep, *e, *edot, *U, *U_raw, *plant.i_arm, v, w, xc[self.arc],
                             slip_window, *plant.contacts[:, 0], plant.mu_window])  # fmt: skip
                slip_window = plant.mu_window = 0.0
            if why is not None:
                break
            if k in frames:
                frame(k, rows)
            if k == n_ctrl:
                break
            if sc.controller.delay:
                U, held = held, U.copy()  # U_k waits one period: U_{k-1} (0 before the first) is applied
            plant.hold(U, t)
            xc = xc_next.copy()  # the controller's own states at t_{k+1} (forward Euler, derive/sampled.py)
            v_new = plant.forward_speed()  # with the heading measured at t
            # wheel slip |r_w phi' - v| / |v| (undefined near standstill: 0 there)
            slip_now = abs(plant.wheel_speed() - v_new) / abs(v_new) if abs(v_new) > 0.05 else 0.0
            slip_window = max(slip_window, slip_now)
        done.rows = np.array(rows)
        return done

    def compiled(self, frames: set[int], frame) -> _Loop | None:
        """loop.c over the updates (pausing at the frames), or None where it does not apply: a
        controller that is not the built-in compiled step (an export's, the CasADi VM)."""
        from wmrsab._runtime.controller import DiscreteController
        from wmrsab.mujoco import stepper

        control, plant, sc = self.control, self.plant, self.sc
        if type(control) is not DiscreteController or control._vm is not None or control.generator is None:
            return None
        lib, cfg, hold_state = plant.fast[0], plant.fast[1], plant.fast[2]
        gen, dist, sensor = control.generator, sc.disturbance, self.sensor
        xc = np.ascontiguousarray(self.xc, float).copy()
        noise = None if sensor is None or sensor.noise is None else sensor.noise
        c = stepper.LoopConfig(
            step=ctypes.cast(control._c, ctypes.c_void_p), reference=ctypes.cast(gen._c, ctypes.c_void_p),
            measure=None if sensor is None else ctypes.cast(sensor._c, ctypes.c_void_p),
            p=_ptr(control.p), start=_ptr(gen.start), breaks=_ptr(gen._br), coefs=_ptr(gen._cf), pos=_ptr(gen._pos),
            n_pieces=gen.ref.n_pieces, heading=_ptr(gen.heading), path_d=_ptr(gen.d), q_ref=_ptr(gen.q),
            y=_ptr(control.y), xc=_ptr(xc), xc_next=_ptr(control.xc_next),
            sensor_cfg=None if sensor is None else _ptr(sensor.cfg),
            sensor_memory=None if sensor is None else ctypes.addressof(sensor.memory),
            noise=None if noise is None else _ptr(noise), noise_stride=0 if noise is None else noise.shape[1],
            U_at=(ctypes.c_int * 2)(*self.U_at), raw_at=(ctypes.c_int * 2)(*self.raw_at),
            ep_at=(ctypes.c_int * 3)(*self.ep_at), e_at=(ctypes.c_int * 2)(*self.e_at),
            edot_at=(ctypes.c_int * 2)(*self.edot_at), arc=self.arc, n_xc=len(xc),
            qpos_wheel=(ctypes.c_int * 2)(*(plant.m.joint(n).qposadr[0] for n in ("left", "right"))),
            T_c=self.period, U_max=sc.motor.U_max, blowup=BLOWUP_VOLTS, r_w=plant.r_w, w=dist.w,
            a2=(ctypes.c_double * 2)(*dist.a2), b2=(ctypes.c_double * 2)(*dist.b2),
            open_U=(ctypes.c_double * 2)(*(self.open_loop or (0.0, 0.0))), n_ctrl=self.n_ctrl, every=self.every,
            delay=int(bool(sc.controller.delay)), open_loop=int(self.open_loop is not None),
        )  # fmt: skip
        s = stepper.LoopState(theta=plant.theta, theta_prev=plant.theta_prev)
        rows = np.zeros((_row_count(self.n_ctrl, self.every), len(SERIES)))
        done = _Loop(rows, np.zeros(4), np.zeros(3), compiled=True)
        stops = sorted(frames) + [self.n_ctrl]
        for stop in stops:
            code = lib.wmrsab_mujoco_periods(
                plant.m._address, plant.d._address, cfg, hold_state, c, s, rows.ctypes.data, len(rows), stop
            )
            if code == stepper.FAILED:
                raise WmrsabError("the generated controller step failed to evaluate")
            if code == stepper.DIVERGED:
                t = s.k * self.period
                why = "MuJoCo reported an unstable acceleration" if s.why == 1 else f"|U| = {s.peak_raw:.3g} V demanded"
                done.status, done.message, done.t_diverged = "diverged", f"diverged at t = {t:.4g} s ({why})", t
                break
            if s.k in frames:
                frame(s.k, rows[: s.n_rows])
            if code == stepper.FINISHED:
                break
        plant.peak_I, plant.peak_mu_used = hold_state.peak_I, hold_state.peak_mu_used
        done.rows, done.J, done.demand = rows[: s.n_rows].copy(), np.array(s.J), np.array(s.demand)
        return done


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
