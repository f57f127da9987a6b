"""The discrete controller (derive/sampled.py) called once per control period: one C call
(wmrsab_controller_step in driver.c), or the CasADi virtual machine when no C compiler is available.

Every size and name comes from generated/model.json ("controller", and "functions" for the sizes):
a change of the controller's state in derive/ flows here, or stops with one line.
"""

from __future__ import annotations

import ctypes

import numpy as np

from wmrsab._runtime.engine import _ptr
from wmrsab._runtime.generated import load_model, model_json
from wmrsab.errors import CompilerUnavailable, StaleGeneratedCode, WmrsabError

_D = ctypes.POINTER(ctypes.c_double)
INPUTS = ("t", "xc", "m", "q_ref", "p", "d", "T_c")  # the order of wmrsab_controller_step's arguments
OUTPUTS = ("y", "xc_next")


def _library() -> ctypes.CDLL:
    """The compiled library (driver.c with the generated code); CompilerUnavailable without gcc."""
    from wmrsab._runtime.compile import compiled_library  # looked up per call: the tests replace it

    return ctypes.CDLL(str(compiled_library(load_model().root)))


class DiscreteController:
    """step(t_k, xc_k, m_k, q_ref_k, d_k, T_c) -> (y_k, xc_{k+1}) with the loop's parameter vector p."""

    def __init__(self, p: np.ndarray) -> None:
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
            self._c.argtypes = [ctypes.c_double, _D, _D, _D, _D, _D, ctypes.c_double, _D, _D]
            self._c.restype = ctypes.c_int
            self._out = (_ptr(self.y), _ptr(self.xc_next))
            self._p = _ptr(self.p)
        except CompilerUnavailable:
            import casadi as ca

            self._vm = ca.Function.load(str(model.root / "casadi" / f"{spec['function']}.casadi"))

    def initial_state(self, x0: dict[str, float]) -> np.ndarray:
        """xc(0) from the continuous loop's initial state by name (the arc from its h1)."""
        return self.initial_state_of(self.state_names, x0)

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
        args = [np.ascontiguousarray(a, float) for a in (xc, m, q_ref, d)]
        if self._c(t, *(_ptr(a) for a in args[:3]), self._p, _ptr(args[3]), T_c, *self._out):
            raise WmrsabError("the generated controller step failed to evaluate")
        return self.y, self.xc_next


class Sensor:
    """The driver's sensor model (sensor_measure in driver.c) called per update: the plant passes
    its true pose, wheel angles and wheel speeds; the controller gets the measurement (encoder
    counts, an odometry pose, seeded noise). None of it in Python: one model for every plant."""

    def __init__(self, settings: np.ndarray, noise: np.ndarray | None, T_c: float) -> None:
        self._c = _library().wmrsab_measure
        self._c.argtypes = [_D, _D, ctypes.c_long, ctypes.c_double, _D, _D, _D, _D, _D]
        self._c.restype = ctypes.c_int
        self.cfg = np.ascontiguousarray(settings, float)
        self.noise = None if noise is None else np.ascontiguousarray(noise, float)
        self.memory, self.m, self.T_c = np.zeros(5), np.zeros(5), T_c

    def __call__(self, k: int, pose: np.ndarray, phi: np.ndarray, omega: np.ndarray) -> np.ndarray:
        args = [np.ascontiguousarray(a, float) for a in (pose, phi, omega)]
        noise = None if self.noise is None else _ptr(self.noise[k])
        self._c(
            _ptr(self.cfg),
            _ptr(self.memory),
            k,
            self.T_c,
            *(_ptr(a) for a in args),
            noise,
            _ptr(self.m),
        )
        return self.m
