"""The MuJoCo plant's inner loop (hold.c) compiled against the MuJoCo the Python package ships, and
called on the package's own mjModel / mjData: 8 us of mj_step per step were wrapped in 50 us of
Python. Where it cannot be built (no headers, no compiler), sim.py's Python loop runs instead:
the same operations, as the tests check."""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path
from typing import Any

from wmrsab.errors import CompilerUnavailable

SOURCE = Path(__file__).resolve().with_name("hold.c")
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


@functools.cache
def library(mujoco_file: str, version: str) -> Any:
    """hold.c built (once per MuJoCo version, in the compile cache) and loaded, or None."""
    from wmrsab._runtime.compile import cached_library

    here = Path(mujoco_file).parent
    include, lib = here / "include", here / f"libmujoco.so.{version}"
    if not (include / "mujoco" / "mujoco.h").is_file() or not lib.is_file():
        return None
    # the soname the package loaded, so the process keeps one MuJoCo (rpath: found without LD paths)
    args = (f"-I{include}", str(SOURCE), str(lib), f"-Wl,-rpath,{here}", "-lm")
    try:
        # keyed by the library's bytes too: a new MuJoCo builds anew
        path = cached_library([SOURCE, include / "mujoco" / "mjdata.h", lib], FLAGS, args, "libhold.so")
    except CompilerUnavailable:
        return None
    so = ctypes.CDLL(str(path))
    so.wmrsab_mujoco_hold.restype = None
    so.wmrsab_mujoco_hold.argtypes = [
        ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(Config), ctypes.POINTER(State),
        ctypes.POINTER(ctypes.c_double * 2), ctypes.POINTER(ctypes.c_double * 2), ctypes.c_double,
    ]  # fmt: skip
    return so
