"""The discrete controller (derive/sampled.py) called once per control period: one C call
(wmrsab_controller_step in driver.c), or the CasADi virtual machine when no C compiler is available;
and the reference generator beside it (reference_posture, derive/reference.py), q_ref(t_k) as a
robot's controller computes it.

Every size and name comes from generated/model.json ("controller", and "functions" for the sizes):
a change of the controller's state in derive/ flows here, or stops with one line.
"""

from __future__ import annotations

import ctypes

import numpy as np

from wmrsab._runtime.engine import _pp, _pp_position, _ptr
from wmrsab._runtime.generated import load_model, model_json
from wmrsab._runtime.inputs import ReferenceData
from wmrsab.errors import CompilerUnavailable, StaleGeneratedCode, WmrsabError

_D = ctypes.POINTER(ctypes.c_double)
INPUTS = ("t", "xc", "m", "q_ref", "p", "d", "T_c")  # the order of wmrsab_controller_step's arguments
OUTPUTS = ("y", "xc_next")


def _library() -> ctypes.CDLL:
    """The compiled library (driver.c with the generated code); CompilerUnavailable without gcc."""
    from wmrsab._runtime.compile import compiled_library  # looked up per call: the tests replace it

    return ctypes.CDLL(str(compiled_library(load_model().root)))


GENERATOR_INPUTS = ("t", "q_ref0", "theta_ref_prev", "p", "d", "p_pos")  # reference_posture's arguments


class ReferenceGenerator:
    """q_ref(t_k) of the trajectory (reference_posture), with the path's derivatives d(t_k): the
    driver's own helper (wmrsab_reference_at, the one the compiled sampled loop calls), or the CasADi
    virtual machine without a C compiler. Calls go forward in time: it carries its last heading."""

    def __init__(self, p: np.ndarray, ref: ReferenceData) -> None:
        spec = model_json()["controller"]["generator"]
        sig = model_json()["functions"][spec["function"]]
        if [n for n, _ in sig["in"]] != list(GENERATOR_INPUTS):
            raise StaleGeneratedCode(f"{spec['function']}: its inputs differ from the driver's (run python -m derive)")
        self.ref, self.p = ref, np.ascontiguousarray(p, float)
        self.start = np.ascontiguousarray(ref.q0, float)
        self.heading = np.array([ref.q0[2]])
        self.q, self.d = np.zeros(3), np.zeros(len(model_json()["reference_data"]))
        self._br, self._cf = _pp(ref)
        self._pos = _pp_position(ref)
        self._vm = None
        try:
            self._c = _library().wmrsab_reference_at
            self._c.argtypes = [ctypes.c_double, _D, _D, _D, ctypes.c_long, _D, _D, _D, _D, _D]
            self._c.restype = ctypes.c_int
            # every array lives as long as this object: their pointers are taken once (a call per period)
            self._args = (_ptr(self.start), _ptr(self.heading), _ptr(self.p), ref.n_pieces, _ptr(self._br),
                          _ptr(self._cf), _ptr(self._pos), _ptr(self.d), _ptr(self.q))  # fmt: skip
        except CompilerUnavailable:
            import casadi as ca

            self._vm = ca.Function.load(str(load_model().root / "casadi" / f"{spec['function']}.casadi"))

    def reset(self) -> None:
        self.heading[0] = self.start[2]

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q_ref(t), d(t)): arrays owned by this object."""
        if self._vm is not None:
            self.d[:] = self.ref.d(np.array([t]))[0]
            q = self._vm(t, self.start, self.heading[0], self.p, self.d, self.ref.position(np.array([t]))[0])
            self.q[:] = np.asarray(q, float).ravel()
            self.heading[0] = self.q[2]
            return self.q, self.d
        if self._c(t, *self._args):
            raise WmrsabError("the generated reference generator failed to evaluate")
        return self.q, self.d

    def along(self, ts: np.ndarray) -> np.ndarray:
        """q_ref at the given increasing times, shape (len(ts), 3); the generator is left as it was."""
        saved = self.heading[0]
        self.reset()
        out = np.array([self(float(t))[0].copy() for t in ts])
        self.heading[0] = saved
        return out


class DiscreteController:
    """step(t_k, xc_k, m_k, q_ref_k, d_k, T_c) -> (y_k, xc_{k+1}) with the loop's parameter vector p;
    update(t_k, xc_k, m_k, T_c) adds q_ref(t_k) from the reference generator (when given ref)."""

    def __init__(self, p: np.ndarray, ref: ReferenceData | None = None) -> None:
        spec = model_json()["controller"]
        sig = model_json()["functions"][spec["function"]]
        if [n for n, _ in sig["in"]] != list(INPUTS) or [n for n, _ in sig["out"]] != list(OUTPUTS):
            raise StaleGeneratedCode(
                f"{spec['function']}: its inputs or outputs differ from the driver's (run python -m derive)"
            )
        self.size = dict(sig["in"] + sig["out"])
        self.state_names: tuple[str, ...] = tuple(spec["state"])
        self.measured: tuple[str, ...] = tuple(spec["measured"])
        self.reference: tuple[str, ...] = tuple(spec["reference"])
        self.outputs: tuple[str, ...] = tuple(spec["outputs"])
        if (len(self.state_names), len(self.outputs), len(self.measured)) != (
            self.size["xc"],
            self.size["y"],
            self.size["m"],
        ):
            raise StaleGeneratedCode(
                "model.json: the controller's names and its function's sizes differ (run python -m derive)"
            )
        if len(p) != self.size["p"]:
            raise WmrsabError(f"controller_step takes {self.size['p']} parameters, got {len(p)}")
        self.p = np.ascontiguousarray(p, float)
        self.y, self.xc_next = np.zeros(self.size["y"]), np.zeros(self.size["xc"])
        model = load_model()
        self._vm = None
        try:
            self._c = _library().wmrsab_controller_step
            # arrays go as addresses (c_void_p): once per period, data_as would cost more than the step
            addr = ctypes.c_void_p
            self._c.argtypes = [ctypes.c_double, addr, addr, addr, addr, addr, ctypes.c_double, addr, addr]
            self._c.restype = ctypes.c_int
            self._out = (self.y.ctypes.data, self.xc_next.ctypes.data)
            self._p = self.p.ctypes.data
        except CompilerUnavailable:
            import casadi as ca

            self._vm = ca.Function.load(str(model.root / "casadi" / f"{spec['function']}.casadi"))
        self.generator = None if ref is None else ReferenceGenerator(p, ref)

    def initial_state(self, x0: dict[str, float]) -> np.ndarray:
        """xc(0) from the continuous loop's initial state by name (the arc from its h1); the
        generator starts again."""
        if self.generator is not None:
            self.generator.reset()
        return self.initial_state_of(self.state_names, x0)

    def update(self, t: float, xc: np.ndarray, m: np.ndarray, T_c: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y_k, xc_{k+1}, q_ref(t_k)): the generator, then the step, as an export's wmrsab_step does."""
        if self.generator is None:
            raise WmrsabError("DiscreteController.update needs the reference (ref=)")
        q_ref, d = self.generator(t)
        y, nxt = self.step(t, xc, m, q_ref, d, T_c)
        return y, nxt, q_ref

    @staticmethod
    def initial_state_of(names: tuple[str, ...], x0: dict[str, float]) -> np.ndarray:
        return np.array([x0["h1" if n == "h1_odo" else n] for n in names], float)

    def step(
        self, t: float, xc: np.ndarray, m: np.ndarray, q_ref: np.ndarray, d: np.ndarray, T_c: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """y_k and xc_{k+1} (arrays owned by this object: copy what must outlive the next step)."""
        if self._vm is not None:
            y, nxt = self._vm(t, xc, m, q_ref, self.p, d, T_c)
            self.y[:], self.xc_next[:] = np.asarray(y, float).ravel(), np.asarray(nxt, float).ravel()
            return self.y, self.xc_next
        xc, m, q_ref, d = (np.ascontiguousarray(a, float) for a in (xc, m, q_ref, d))  # alive over the call
        if self._c(t, xc.ctypes.data, m.ctypes.data, q_ref.ctypes.data, self._p, d.ctypes.data, T_c, *self._out):
            raise WmrsabError("the generated controller step failed to evaluate")
        return self.y, self.xc_next


class Sensor:
    """The driver's sensor model (sensor_measure in driver.c) called per update: the plant passes
    its true pose, wheel angles and wheel speeds; the controller gets the measurement (encoder
    counts, an odometry pose, seeded noise). None of it in Python: one model for every plant."""

    def __init__(self, settings: np.ndarray, noise: np.ndarray | None, T_c: float) -> None:
        lib = _library()
        self._c = lib.wmrsab_measure
        self._c.argtypes = [_D, ctypes.c_void_p, ctypes.c_long, ctypes.c_double, _D, _D, _D, _D, _D]
        self._c.restype = ctypes.c_int
        self.cfg = np.ascontiguousarray(settings, float)
        self.noise = None if noise is None else np.ascontiguousarray(noise, float)
        # the sensor's memory (sensors.h wmrsab_sensor_memory: both wheels' last counts, the odometry pose)
        lib.wmrsab_sensor_memory_size.restype = ctypes.c_size_t
        self.memory = ctypes.create_string_buffer(lib.wmrsab_sensor_memory_size())
        self.m, self.T_c = np.zeros(len(model_json()["controller"]["measured"])), T_c

    def __call__(self, k: int, pose: np.ndarray, phi: np.ndarray, omega: np.ndarray) -> np.ndarray:
        args = [np.ascontiguousarray(a, float) for a in (pose, phi, omega)]
        noise = None if self.noise is None else _ptr(self.noise[k])
        self._c(
            _ptr(self.cfg),
            ctypes.addressof(self.memory),
            k,
            self.T_c,
            *(_ptr(a) for a in args),
            noise,
            _ptr(self.m),
        )
        return self.m


def chatter_rms(u: np.ndarray, T_c: float) -> float:
    """The RMS above driver.c's CHATTER_HZ of the samples u_0 .. u_n of one U over their second half,
    as the sampled loop reports chatter_rms: the same compiled filter, on any sequence."""
    u = np.ascontiguousarray(u, float)
    f = _library().wmrsab_chatter_rms
    f.argtypes, f.restype = [_D, ctypes.c_long, ctypes.c_double], ctypes.c_double
    return float(f(_ptr(u), len(u), T_c))
