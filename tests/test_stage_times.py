"""The compiled driver evaluates a path's data at the right stage times (issue 22, a blind spot of
the gate): a mutated driver that reads the midpoint stages' data at t + h instead of t + h/2 kept
every index within 3e-7 (the error control paid for it in 14x the steps), so the check compares
single steps, where nothing compensates.

With levels = 0 the adaptive driver takes exactly the steps of the fixed one (h = h_max), through
the same ETDRK4 step function: the two must agree to rounding on a spline path. The fixed driver
is checked against SciPy's DOP853 of the plain-Python model fed the same path data."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import wmrsab

ROOT = Path(__file__).resolve().parent.parent
COMMON = {"T": 2.0, "sample": 0.01, "switching": "smooth", "friction_sign": "smooth"}


def _base():
    return wmrsab.load(ROOT / "examples" / "logged-path.toml")


def adaptive_vs_fixed_gap() -> float:
    """The largest relative state gap between an adaptive run restricted to h = h_max and the fixed run."""
    base = _base()
    a = wmrsab.simulate(wmrsab.with_changes(base, {"simulation": {**COMMON, "h_max": 0.01, "levels": 0}}))
    f = wmrsab.simulate(
        wmrsab.with_changes(base, {"simulation": {**COMMON, "integrator": "fixed", "h": 0.01, "h_start": 0.01}})
    )
    assert a.status == "ok" and f.status == "ok"
    return float(np.max(np.abs(a.states - f.states) / (1 + np.abs(f.states))))


def test_the_adaptive_driver_s_steps_equal_the_fixed_driver_s_on_a_spline_path():
    assert adaptive_vs_fixed_gap() < 1e-12  # measured 4.8e-15


def test_the_fixed_driver_on_a_spline_path_matches_dop853():
    import importlib.util

    from scipy.integrate import solve_ivp

    from wmrsab._runtime.generated import load_model
    from wmrsab.reference import build
    from wmrsab.simulate import initial_state, parameter_vector

    sc = wmrsab.with_changes(
        _base(), {"simulation": {**COMMON, "T": 0.5, "integrator": "fixed", "h": 0.000625, "h_start": 0.000625}}
    )
    r = wmrsab.simulate(sc)
    model = load_model()
    spec = importlib.util.spec_from_file_location("numpy_model", model.root / "numpy_model.py")
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    rhs, ref, p = mod.closed_loop_derived, build(sc), parameter_vector(sc).tolist()
    sol = solve_ivp(
        lambda t, x: rhs(t, x.tolist(), p, ref.d(np.array([t]))[0].tolist()),
        (0.0, 0.5), initial_state(sc, model, ref), method="DOP853", rtol=1e-11, atol=1e-13, t_eval=r.t,
    )  # fmt: skip
    gap = np.abs(r.states - sol.y.T) / (1 + np.abs(sol.y.T))
    # ETDRK4's own error in the start-up transient: 4.2e-4 at h = 2.5 ms, 3.0e-6 at h / 4 (fourth order)
    assert gap.max() < 2e-5


MUTANT = """
import sys, wmrsab._runtime.compile as c
from wmrsab._runtime.generated import load_model
c.DRIVER = type(c.DRIVER)(sys.argv[1])
c.compiled_library(load_model().root)  # the mutant must build: a fallback engine would hide it
sys.path.insert(0, sys.argv[2])
from test_stage_times import adaptive_vs_fixed_gap
print(adaptive_vs_fixed_gap())
"""


@pytest.mark.slow(reason="a compile of a mutant driver")
def test_the_stage_time_check_fails_on_a_driver_that_reads_the_midpoint_data_at_t_plus_h(tmp_path):
    source = (ROOT / "wmrsab" / "_runtime" / "driver.c").read_text()
    head, tail = source.split("static int adaptive_segment(", 1)
    right = "pp_eval(n_pp, breaks, coefs, t + 0.5 * h, dd + ND);"
    assert right in tail
    mutant = tmp_path / "driver.c"
    mutant.write_text(
        head + "static int adaptive_segment(" + tail.replace(right, "pp_eval(n_pp, breaks, coefs, t + h, dd + ND);", 1)
    )
    runtime = ROOT / "wmrsab" / "_runtime"
    own = {"fast_tanh.h", *(h for h in re.findall(r'#include "([^"]+)"', source) if (runtime / h).is_file())}
    for header in own:  # the driver's own includes (fast_tanh.h, sensors.h), beside it
        (tmp_path / header).write_text((runtime / header).read_text())
    proc = subprocess.run(
        [sys.executable, "-c", MUTANT, str(mutant), str(Path(__file__).parent)],
        capture_output=True, text=True, timeout=600, env={**os.environ, "WMRSAB_CACHE": str(tmp_path / "cache")},
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert float(proc.stdout.strip().splitlines()[-1]) > 1e-6  # measured 2.1e-3
