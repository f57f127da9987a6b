"""The MuJoCo plant's loop in C (hold.c: the MuJoCo steps of a period; loop.c: the periods, with the
compiled controller) built against the MuJoCo the Python package ships, and called on the
package's own mjModel / mjData: 8 us of mj_step per step were wrapped in 50 us of Python. Where it
cannot be built (no headers, no compiler), sim.py's Python loop runs instead: the same operations,
as the tests check."""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path
from typing import Any

from wmrsab.errors import CompilerUnavailable

HERE = Path(__file__).resolve().parent
SOURCES = (HERE / "hold.h", HERE / "hold.c", HERE / "loop.c")
FLAGS = ("-O2", "-fPIC", "-shared", "-fno-math-errno")


class Config(ctypes.Structure):
    _fields_ = [
        *[(n, ctypes.c_double) for n in ("decay", "emf", "torque_per_amp", "R_m", "I_max", "U_max", "dt", "w")],
        ("a1", ctypes.c_double * 3),
        ("b1", ctypes.c_double * 3),
        *[(n, ctypes.c_int) for n in ("current_limit", "saturation", "sub")],
        ("dof", ctypes.c_int * 2),
        ("wheel_geom", ctypes.c_int * 2),
        ("ground", ctypes.c_int),
    ]


class State(ctypes.Structure):
    _fields_ = [
        ("i_arm", ctypes.c_double * 2),
        ("peak_I", ctypes.c_double),
        ("mu_window", ctypes.c_double),
        ("peak_mu_used", ctypes.c_double),
        ("contacts", ctypes.c_double * 4),
    ]


_D = ctypes.POINTER(ctypes.c_double)


class LoopConfig(ctypes.Structure):
    """loop.c wmrsab_loop_cfg."""

    _fields_ = [
        *[(n, ctypes.c_void_p) for n in ("step", "reference", "measure")],
        *[(n, _D) for n in ("p", "start", "breaks", "coefs", "pos")],
        ("n_pieces", ctypes.c_long),
        *[(n, _D) for n in ("heading", "path_d", "q_ref", "y", "xc", "xc_next", "sensor_cfg")],
        ("sensor_memory", ctypes.c_void_p),
        ("noise", _D),
        ("noise_stride", ctypes.c_long),
        *[
            (n, ctypes.c_int * size)
            for n, size in (("U_at", 2), ("raw_at", 2), ("ep_at", 3), ("e_at", 2), ("edot_at", 2))
        ],
        *[(n, ctypes.c_int) for n in ("arc", "n_xc")],
        ("qpos_wheel", ctypes.c_int * 2),
        *[(n, ctypes.c_double) for n in ("T_c", "U_max", "blowup", "r_w", "w")],
        *[(n, ctypes.c_double * 2) for n in ("a2", "b2", "open_U")],
        *[(n, ctypes.c_long) for n in ("n_ctrl", "every")],
        *[(n, ctypes.c_int) for n in ("delay", "open_loop")],
    ]


class LoopState(ctypes.Structure):
    """loop.c wmrsab_loop_state."""

    _fields_ = [
        *[(n, ctypes.c_long) for n in ("k", "n_rows")],
        ("hold_pending", ctypes.c_int),
        *[(n, ctypes.c_double) for n in ("theta", "theta_prev")],
        *[(n, ctypes.c_double * 4) for n in ("J", "prev_rates")],
        ("have_prev", ctypes.c_int),
        ("demand", ctypes.c_double * 3),
        ("slip_window", ctypes.c_double),
        *[(n, ctypes.c_double * 2) for n in ("held", "U")],
        ("peak_raw", ctypes.c_double),
        ("why", ctypes.c_int),
    ]


PAUSED, FINISHED, DIVERGED, FAILED = range(4)  # wmrsab_mujoco_periods' returns


@functools.cache
def library(mujoco_file: str, version: str) -> Any:
    """hold.c built (once per MuJoCo version, in the compile cache) and loaded, or None."""
    from wmrsab._runtime.compile import cached_library

    here = Path(mujoco_file).parent
    include, lib = here / "include", here / f"libmujoco.so.{version}"
    if not (include / "mujoco" / "mujoco.h").is_file() or not lib.is_file():
        return None
    # the soname the package loaded, so the process keeps one MuJoCo (rpath: found without LD paths)
    args = (
        f"-I{include}",
        f"-I{HERE}",
        *(str(f) for f in SOURCES if f.suffix == ".c"),
        str(lib),
        f"-Wl,-rpath,{here}",
        "-lm",
    )
    try:
        # keyed by the library's bytes too: a new MuJoCo builds anew
        path = cached_library([*SOURCES, include / "mujoco" / "mjdata.h", lib], FLAGS, args, "libhold.so")
    except CompilerUnavailable:
        return None
    so = ctypes.CDLL(str(path))
    so.wmrsab_mujoco_hold.restype = None
    so.wmrsab_mujoco_hold.argtypes = [
        ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(Config), ctypes.POINTER(State),
        ctypes.POINTER(ctypes.c_double * 2), ctypes.POINTER(ctypes.c_double * 2), ctypes.c_double,
    ]  # fmt: skip
    so.wmrsab_mujoco_periods.restype = ctypes.c_int
    so.wmrsab_mujoco_periods.argtypes = [
        ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(Config), ctypes.POINTER(State), ctypes.POINTER(LoopConfig),
        ctypes.POINTER(LoopState), ctypes.c_void_p, ctypes.c_long, ctypes.c_long,
    ]  # fmt: skip
    return so
