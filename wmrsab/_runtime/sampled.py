"""The sampled loop in compiled code (driver.c run_sampled): the discrete controller of
derive/sampled.py every control period T_c, the plant with U held in between, crossed by the
error-controlled ETDRK4 steps landing on every update time.

Names and sizes come from generated/model.json ("controller", its "held_loops"): the measured and
reference states are found in the held loop's state by name, the outputs by name.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import numpy as np

from wmrsab._runtime.engine import Adaptive, CompiledEngine, Peaks, StepStats, _pp, _pp_position, _ptr
from wmrsab._runtime.etd import ladder
from wmrsab._runtime.generated import model_json
from wmrsab._runtime.inputs import ReferenceData
from wmrsab.errors import StaleGeneratedCode, WmrsabError

_D = ctypes.POINTER(ctypes.c_double)
# the outputs the driver reads, in the order of its index array after the measured and reference states
DRIVER_OUTPUTS = ("U1", "U2", "U1_raw", "U2_raw", "e_p1", "e_p2", "e_p3", "e1", "e2", "edot1", "edot2")
SENSOR_ORDER = ("x", "y", "theta", "v", "w")  # what sensor_measure in driver.c writes


@dataclass(frozen=True)
class SampledLayout:
    loop: str  # the held loop: zoh_<variant>
    state: tuple[str, ...]  # of the held loop: the plant and the reference robot
    params: tuple[str, ...]  # the closed loop's, then U1_hold, U2_hold
    controller_state: tuple[str, ...]
    measured: tuple[str, ...]
    reference: tuple[str, ...]
    outputs: tuple[str, ...]

    @classmethod
    def of(cls, variant: str) -> SampledLayout:
        spec = model_json()["controller"]
        held = spec["held_loops"][f"zoh_{variant}"]
        return cls(
            f"zoh_{variant}", tuple(held["state"]), tuple(held["params"]), tuple(spec["state"]),
            tuple(spec["measured"]), tuple(spec["reference"]), tuple(spec["outputs"]),
        )  # fmt: skip

    def driver_indices(self) -> np.ndarray:
        """io of run_sampled: the measured and reference states in the held state, the outputs, h1."""
        from wmrsab._runtime.inputs import ND

        if len(self.reference) != 3 or len(model_json()["reference_data"]) != ND:
            raise StaleGeneratedCode(
                "model.json: the controller's reference posture or path data differ in size from the driver's "
                f"(3 and {ND}); run python -m derive, or update driver.c"
            )
        if self.measured != SENSOR_ORDER:
            raise StaleGeneratedCode(
                f"model.json: the controller measures {', '.join(self.measured)}; the driver's sensor model "
                f"writes {', '.join(SENSOR_ORDER)} (run python -m derive, or update driver.c)"
            )
        where = [self.state.index(n) for n in (*self.measured, *self.reference)]
        where += [self.outputs.index(n) for n in DRIVER_OUTPUTS]
        where.append(self.state.index("h1"))
        return np.array(where, dtype=np.intc)


@dataclass(frozen=True)
class SampledRun:
    states: np.ndarray  # (rows, n) the held loop's states at the samples
    controller: np.ndarray  # (rows, nxc) the controller's states
    outputs: np.ndarray  # (rows, ny) its outputs
    J: np.ndarray  # (4,) the trapezoidal integrals of (77)-(80) over the updates, times T
    completed: bool
    updates: int  # controller updates done
    chatter: tuple[float, float]  # RMS of U1, U2 above 5 Hz over [T/2, T] (driver.c CHATTER_HZ)
    peaks: Peaks  # the plant's monitor at every accepted step between updates
    demand: tuple[float, float, float]  # peak |U1_raw|, |U2_raw| over the updates, time above U_max


def _checked(a: np.ndarray | None, size: int) -> np.ndarray | None:
    """A contiguous array of the size the driver reads, or None (NULL)."""
    if a is None:
        return None
    a = np.ascontiguousarray(a, float)
    if a.size != size:
        raise WmrsabError(f"the sampled loop's driver expects {size} values, got {a.size}")
    return a


def _bind(lib: ctypes.CDLL, loop: str):
    run = getattr(lib, f"wmrsab_run_sampled_{loop}")
    run.restype = ctypes.c_long
    run.argtypes = [
        ctypes.c_int, _D, _D, ctypes.c_int, _D, ctypes.c_long, ctypes.c_int, ctypes.c_long, _D, _D, _D, _D,
        ctypes.c_double, ctypes.c_long, ctypes.c_long, ctypes.c_long, ctypes.c_double, ctypes.c_double, _D,
        ctypes.POINTER(ctypes.c_int), ctypes.c_int, _D, ctypes.c_int, ctypes.c_int, _D, _D, ctypes.c_void_p,
        ctypes.c_void_p, _D, _D, _D, ctypes.POINTER(ctypes.c_int), _D, _D,
    ]  # fmt: skip
    stiff = getattr(lib, f"wmrsab_stiff_{loop}")
    stiff.restype = ctypes.c_long
    stiff.argtypes = [_D, _D, _D, ctypes.c_long]
    return run, stiff


def run_sampled(
    eng: CompiledEngine, lay: SampledLayout, x0: np.ndarray, p: np.ndarray, xc0: np.ndarray, ref: ReferenceData,
    T_c: float, n_ctrl: int, every: int, a: Adaptive, delay: int, stats: StepStats,
    sensor: np.ndarray | None = None, noise: np.ndarray | None = None, exported: tuple[int, int | None] | None = None,
) -> SampledRun:  # fmt: skip
    """n_ctrl updates of period T_c from (x0, xc0); rows every `every` updates. a.h_max: the
    largest step between updates (T_c / a whole number). sensor: [counts, odometry, r_w, b] of the
    driver's sensor model (None: the exact states); noise: (n_ctrl + 1, 5) additions to x, y, theta
    and the wheel speeds; exported: the addresses of an export's wmrsab_sil_step and of the
    wmrsab_state it steps, to call instead of the built-in generator and step (software in the loop)."""
    if len(x0) != len(lay.state) or len(p) != len(lay.params) or len(xc0) != len(lay.controller_state):
        raise WmrsabError(f"loop {lay.loop}: sizes given differ from model.json's")
    run, stiff = _bind(eng.lib, lay.loop)
    sensor, noise = _checked(sensor, 4), _checked(noise, 5 * (n_ctrl + 1))
    p = np.ascontiguousarray(p, float).copy()  # the driver writes the held U into its last two entries
    x0, xc0 = np.ascontiguousarray(x0, float), np.ascontiguousarray(xc0, float)
    cap = len(x0) ** 2
    L = np.empty(cap)
    n = stiff(_ptr(p), _ptr(np.ascontiguousarray(ref.d(np.zeros(1))[0], float)), _ptr(L), cap)
    if n < 0:
        raise WmrsabError(f"the compiled linear part of loop {lay.loop} failed (out of memory?)")
    c = np.ascontiguousarray(ladder(L[: n * n].reshape((n, n), order="F"), a.h_max, a.levels))
    rows = n_ctrl // every + 1
    xs = np.full((rows, len(x0)), np.nan)
    xcs = np.full((rows, len(xc0)), np.nan)
    ys = np.full((rows, len(lay.outputs)), np.nan)
    io = lay.driver_indices()
    br, cf = _pp(ref)
    pos = _pp_position(ref)
    start = np.ascontiguousarray(ref.q0, float)
    level = ctypes.c_int(stats.start_level(a.levels))
    info = np.array([0.0, 0.0, np.inf, np.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.nan, np.nan, 0.0, 0.0, 0.0, 0.0])
    info[15] = p[lay.params.index("U_max")]  # the demand's limit: the driver times the updates above it
    peaks = Peaks(model_json()["monitors"][lay.loop])
    sub = round(T_c / a.h_max)
    done = run(
        len(x0), _ptr(x0), _ptr(p), len(p) - 2, _ptr(c), c.shape[1], a.levels, ref.n_pieces, _ptr(br), _ptr(cf),
        _ptr(pos), _ptr(start), T_c, n_ctrl, every, sub, a.rtol, a.atol, _ptr(a.scale_for(len(x0))),
        io.ctypes.data_as(ctypes.POINTER(ctypes.c_int)), len(xc0), _ptr(xc0), len(lay.outputs), delay,
        None if sensor is None else _ptr(sensor), None if noise is None else _ptr(noise), *(exported or (None, None)), _ptr(xs), _ptr(xcs), _ptr(ys), ctypes.byref(level),
        _ptr(info), _ptr(peaks.values),
    )  # fmt: skip
    if done < -1 or (done == -1 and math.isnan(info[3])):
        raise WmrsabError("the compiled sampled loop could not allocate its work memory")
    stats.level, stats.accepted, stats.rejected = (
        level.value,
        stats.accepted + int(info[0]),
        stats.rejected + int(info[1]),
    )
    stats.h_smallest, stats.t_fail, stats.forced = (
        min(stats.h_smallest, float(info[2])),
        float(info[3]),
        stats.forced + int(info[4]),
    )
    kept = done + 1
    return SampledRun(
        xs[:kept], xcs[:kept], ys[:kept], info[5:9].copy(), int(info[9]) == n_ctrl, int(info[9]),
        (float(info[10]), float(info[11])), peaks, (float(info[12]), float(info[13]), float(info[14])),
    )  # fmt: skip
