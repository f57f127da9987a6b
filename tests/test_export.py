"""`wmrsab export`: the discrete controller as dependency-free C that builds pedantically, carries
no allocation, and replays a simulated run bit for bit (double) or within a stated error (single)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from conftest import run_cli

pytestmark = pytest.mark.skipif(not (shutil.which("gcc") and shutil.which("make")), reason="needs gcc and make")


def _export(tmp_path: Path, *extra: str, text: str = "[controller]\nperiod = 0.001\n", name: str = "ctrl") -> Path:
    f = tmp_path / f"{name}.toml"
    f.write_text(text)
    out = tmp_path / name
    proc = run_cli("export", "--scenario", f, "--out", out, *extra)
    assert proc.returncode == 0, proc.stderr
    return out


def _make(folder: Path, *target: str) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "-C", str(folder), *target], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    return _export(tmp_path_factory.mktemp("export"))


def test_the_export_builds_pedantically_and_replays_the_simulation_bit_for_bit(exported):
    proc = _make(exported, "-B", "check")  # -B: rebuilt here, not the build the export measured
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "-std=c99 -Wall -Wextra -Werror -pedantic -O2" in proc.stdout
    assert "2001 steps, largest error of U and q_ref relative to 1 + |value|: 0.000e+00" in proc.stdout


def test_the_export_is_clean_under_address_and_undefined_behaviour_sanitizers(exported):
    proc = _make(exported, "sanitize")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "runtime error" not in proc.stderr and "ERROR: AddressSanitizer" not in proc.stderr


def test_the_controller_objects_need_nothing_but_libm(exported):
    assert _make(exported, "controller.o").returncode == 0
    nm = subprocess.run(
        ["nm", "-u", str(exported / "controller.o"), str(exported / "wmrsab_core.o")], capture_output=True, text=True
    )
    undefined = {line.split()[-1] for line in nm.stdout.splitlines() if line.strip() and not line.endswith(":")}
    undefined -= {"wmrsab_controller_step", "wmrsab_reference_posture"}  # the core, defined in the other object
    assert not undefined & {"malloc", "calloc", "realloc", "free", "printf", "fopen"}, undefined
    allowed = {"fmax", "fmin", "pow", "sincos", "sin", "cos", "sqrt", "tanh", "fabs", "exp", "atan2", "remainder"}
    assert undefined <= allowed


def test_single_precision_builds_and_states_its_error(tmp_path, monkeypatch):
    pytest.importorskip("mujoco")
    out = _export(
        tmp_path, "--precision", "single", name="single", text="[controller]\nperiod = 0.002\n[simulation]\nT = 20.0\n"
    )
    assert "typedef float wmrsab_real;" in (out / "wmrsab_controller.h").read_text()
    # the float controller in the MuJoCo loop against the double one: its index change, stated
    info = json.loads((out / "wmrsab-export.json").read_text())
    moved = info["single_in_the_loop"]["moved"]
    assert set(moved) == {"e1", "e2", "e3", "e4"} and max(moved.values()) < 0.5
    assert "single precision in the loop (MuJoCo, T = 20 s)" in (out / "README.md").read_text()
    import wmrsab
    from wmrsab import export as ex
    from wmrsab.scenario import paper_scenario

    with pytest.raises(wmrsab.WmrsabError, match="double-precision export only"):
        wmrsab.simulate(paper_scenario(controller={"period": 0.002}, simulation={"T": 2.0}), controller=out)
    monkeypatch.setattr(ex, "SINGLE_TOLERANCE", 0.0)  # any move is then said, in one warning line
    with pytest.warns(RuntimeWarning, match=r"in single precision e\d moves by .* against the double"):
        ex.single_in_the_loop(paper_scenario(simulation={"T": 20.0}), out, 0.002)
    strict = _make(out, "-B", "check", "TOL=1e-12")
    assert strict.returncode != 0  # not within 1e-12: single precision
    own = _make(out, "check")  # the precision's own tolerance: 10 x the error measured at export
    assert own.returncode == 0, own.stdout + own.stderr
    error = float(own.stdout.split("1 + |value|: ")[1].split()[0])
    assert 1e-8 < error < 1e-2  # measured 8.0e-5 over 2 s at 2 ms
    assert (
        info["replay_tolerance"] >= 10 * error
        and f"TOL ?= {info['replay_tolerance']:.2g}" in (out / "Makefile").read_text()
    )
    # float means float: the single build calls only float libm, and no double helper on the M4F
    assert _make(out, "controller.o").returncode == 0
    nm = subprocess.run(["nm", "-u", str(out / "controller.o"), str(out / "wmrsab_core.o")], capture_output=True,
                        text=True)  # fmt: skip
    undefined = {line.split()[-1] for line in nm.stdout.splitlines() if line.strip() and not line.endswith(":")}
    undefined -= {"wmrsab_controller_step", "wmrsab_reference_posture", "memset"}
    assert undefined and all(name.endswith("f") for name in undefined), undefined
    if shutil.which("arm-none-eabi-gcc"):
        assert _make(out, "m4").returncode == 0
        arm = subprocess.run(["arm-none-eabi-nm", "-u", str(out / "wmrsab_core.m4.o"),
                              str(out / "wmrsab_controller.m4.o")], capture_output=True, text=True)  # fmt: skip
        assert "__aeabi_d" not in arm.stdout and " sin\n" not in arm.stdout, arm.stdout


def test_a_tuned_scenario_exports_its_gains_as_is(tmp_path):
    out = _export(tmp_path, text="[controller]\nperiod = 0.002\n[gains]\nk3 = [35.5, 36.25]\n", name="tuned")
    params = (out / "params.h").read_text()
    assert "35.5,  /* k3_1 */" in params and "36.25,  /* k3_2 */" in params
    assert json.loads((out / "wmrsab-export.json").read_text())["period"] == 0.002
    assert _make(out, "check").returncode == 0


@pytest.mark.parametrize(
    ("args", "code", "needle"),
    [
        (("--precision", "half"), 2, "--precision"),
        (("--scenario", "FIXED"), 2, "controller.period"),
        (("--out", "FILE"), 1, "not an export folder"),
    ],
)
def test_bad_export_requests_are_one_line(tmp_path, args, code, needle):
    fixed = tmp_path / "fixed.toml"
    fixed.write_text('[controller]\nperiod = 0.001\n[simulation]\nintegrator = "fixed"\n')
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    swap = {"FIXED": str(fixed), "FILE": str(busy)}
    args = tuple(swap.get(a, a) for a in args)
    if "--out" not in args:
        args = (*args, "--out", str(tmp_path / "o"))
    proc = run_cli("export", *args)
    assert proc.returncode == code, proc.stderr
    assert needle in proc.stderr.strip().splitlines()[-1]
    assert "Traceback" not in proc.stderr


def test_the_export_readme_states_the_measured_step_time(exported):
    readme = (exported / "README.md").read_text()
    assert "## Measured at export" in readme and "step time: median" in readme
    assert "largest error of U and q_ref relative to 1 + |value|: 0.000e+00" in readme


@pytest.mark.skipif(not shutil.which("arm-none-eabi-gcc"), reason="no arm-none-eabi-gcc (Debian: gcc-arm-none-eabi)")
def test_the_export_cross_compiles_for_a_cortex_m4f_and_states_size_and_stack(exported):
    proc = _make(exported, "m4")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "wmrsab_core.m4.o" in proc.stdout and "wmrsab_step" in proc.stdout
    readme = (exported / "README.md").read_text()
    assert "Cortex-M4F" in readme and "stack (bytes, -fstack-usage)" in readme


def test_the_mujoco_plant_runs_the_exported_c_bit_for_bit_with_the_built_in_step(tmp_path):
    """Software in the loop: the export's own C (init, step, its params.h) at the same period gives
    the same run as the built-in controller, every sample of every series, in double precision."""
    pytest.importorskip("mujoco")
    import numpy as np

    import wmrsab
    from wmrsab.export import export
    from wmrsab.mujoco.sim import run

    sc = wmrsab.paper_scenario(controller={"period": 0.002}, simulation={"T": 10.0})
    export(sc, tmp_path / "ctrl")
    built_in, exported = run(sc), run(sc, controller=tmp_path / "ctrl")
    assert built_in.status == exported.status == "ok"
    assert built_in.indices == exported.indices
    assert all(np.array_equal(built_in[c], exported[c]) for c in built_in.columns)
    other = wmrsab.paper_scenario(controller={"period": 0.002}, simulation={"T": 10.0}, gains={"k3": 35.0})
    with pytest.raises(wmrsab.ScenarioError, match="other parameters than this scenario"):
        run(other, controller=tmp_path / "ctrl")


def test_the_analytic_sampled_loop_runs_the_exported_c_bit_for_bit(exported, tmp_path):
    """The compiled driver calls the export's wmrsab_step instead of the built-in step: the whole
    paper run at 1 kHz (100 s) is the same, every sample of every series."""
    import numpy as np

    import wmrsab

    sc = wmrsab.paper_scenario(controller={"period": 0.001})
    built_in, sil = wmrsab.simulate(sc), wmrsab.simulate(sc, controller=exported)
    assert built_in.status == sil.status == "ok" and built_in.indices == sil.indices
    assert all(np.array_equal(built_in[c], sil[c]) for c in built_in.columns)


def test_controller_is_refused_without_a_period_and_for_a_folder_that_is_no_export(tmp_path, exported):
    proc = run_cli("simulate", "--controller", exported, "--out", tmp_path / "o")
    assert proc.returncode == 2 and "controller.period > 0" in proc.stderr.strip().splitlines()[-1]
    pytest.importorskip("mujoco")
    proc = run_cli("simulate", "--plant", "mujoco", "--controller", tmp_path, "--out", tmp_path / "o")
    assert proc.returncode == 2 and "not an export folder" in proc.stderr.strip().splitlines()[-1]


@pytest.mark.parametrize(
    "marker, needle",
    [
        ("{not json", "not readable as JSON"),
        ("[]", "precision must be"),
        ('{"precision": "quad"}', "precision must be"),
        ('{"precision": "single"}', "is not a single build"),  # forged: it segfaulted the loop
    ],
)
def test_damaged_or_forged_export_metadata_is_one_line_and_exit_2(tmp_path, exported, marker, needle):
    folder = tmp_path / "copy"
    shutil.copytree(exported, folder)
    (folder / "wmrsab-export.json").write_text(marker)
    scenario = tmp_path / "s.toml"
    scenario.write_text("[controller]\nperiod = 0.001\n[simulation]\nT = 1.0\n")
    proc = run_cli("simulate", "--scenario", scenario, "--controller", folder, "--out", tmp_path / "o")
    assert proc.returncode == 2 and needle in proc.stderr.strip().splitlines()[-1], proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_relative_export_folder_builds_and_runs(tmp_path, exported):
    """gcc runs in the folder: a relative --controller (or --out) path used to fail to link."""
    shutil.copytree(exported, tmp_path / "exp")
    scenario = tmp_path / "s.toml"
    scenario.write_text("[controller]\nperiod = 0.001\n[simulation]\nT = 1.0\n")
    proc = run_cli("simulate", "--scenario", "s.toml", "--controller", "exp", "--out", "o", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("example", ["figure-eight", "waypoints"])
def test_a_path_exports_its_reference_generator_and_replays_bit_for_bit(tmp_path, example):
    """The export computes q_ref(t_k) itself: the figure-eight in closed form, a waypoint path from
    the spline's pieces as read-only tables (reference.h); the replay checks q_ref and U."""
    from pathlib import Path

    text = (Path(__file__).parent.parent / "examples" / f"{example}.toml").read_text()
    out = _export(tmp_path, text=text + "\n[controller]\nperiod = 0.002\n", name=example)
    reference = (out / "reference.h").read_text()
    info = json.loads((out / "wmrsab-export.json").read_text())
    assert ("WMRSAB_PATH_POS" in reference) == (example == "waypoints") == (info["path_pieces"] > 0)
    assert ("bytes of read-only tables" in (out / "README.md").read_text()) == (example == "waypoints")
    assert "wmrsab_measurement" in (out / "wmrsab_controller.h").read_text()
    assert (
        "x_ref"
        not in (out / "wmrsab_controller.h").read_text().split("wmrsab_measurement;")[0].split("wmrsab_reference;")[1]
    )
    proc = _make(out, "-B", "check")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "largest error of U and q_ref relative to 1 + |value|: 0.000e+00" in proc.stdout
    sanitized = _make(out, "sanitize")
    assert sanitized.returncode == 0 and "runtime error" not in sanitized.stderr


def test_an_export_for_another_trajectory_is_refused_in_the_loop(exported):
    import wmrsab

    moved = wmrsab.paper_scenario(controller={"period": 0.001}, reference={"q0": [2.0, 0.5, 1.5707963267948966]})
    with pytest.raises(wmrsab.ScenarioError, match="another trajectory than this scenario"):
        wmrsab.simulate(moved, controller=exported)


def test_the_exported_controller_is_re_entrant(exported):
    """Two robots, two states: stepping them interleaved through one loaded library gives what each
    gives alone (no hidden static state in the export)."""
    import numpy as np

    import wmrsab
    from wmrsab.exported import ExportedController
    from wmrsab.parameters import parameter_vector
    from wmrsab.reference import build

    sc = wmrsab.paper_scenario(controller={"period": 0.001})
    rows = np.loadtxt(exported / "replay.csv", delimiter=",", skiprows=2)[:300]
    p, ref = parameter_vector(sc), build(sc)
    robots = [ExportedController(exported, p, ref), ExportedController(exported, p, ref)]
    shifted = rows.copy()
    shifted[:, 1:4] += [0.2, -0.1, 0.05]  # the second robot elsewhere

    def start(ctl, m):
        return ctl.initial_state({"x": m[1], "y": m[2], "theta": m[3]})

    def alone(ctl, data):
        xc, out = start(ctl, data[0]), []
        for row in data:
            y, xc, q = ctl.update(row[0], xc, row[1:6], 0.001)
            out.append(np.r_[y, q])
        return np.array(out)

    a, b = alone(robots[0], rows), alone(robots[1], shifted)
    assert not np.array_equal(a, b)
    xa, xb, both_a, both_b = start(robots[0], rows[0]), start(robots[1], shifted[0]), [], []
    for ra, rb in zip(rows, shifted):
        ya, xa, qa = robots[0].update(ra[0], xa, ra[1:6], 0.001)
        yb, xb, qb = robots[1].update(rb[0], xb, rb[1:6], 0.001)
        both_a.append(np.r_[ya, qa])
        both_b.append(np.r_[yb, qb])
    assert np.array_equal(np.array(both_a), a) and np.array_equal(np.array(both_b), b)


def test_an_interface_whose_sizes_differ_from_the_core_does_not_compile(exported, tmp_path):
    """wmrsab_controller.c checks at compile time that model.json's sizes (its structs) are the
    generated core's: a core with another state size stops the build, naming the check."""
    from wmrsab._runtime.generated import model_json

    folder = tmp_path / "edited"
    shutil.copytree(exported, folder)
    core = folder / "wmrsab_core.h"
    text, n = core.read_text(), len(model_json()["controller"]["state"])
    assert f"#define WMRSAB_CORE_CONTROLLER_STEP_XC {n}\n" in text
    core.write_text(text.replace(f"_CONTROLLER_STEP_XC {n}\n", f"_CONTROLLER_STEP_XC {n + 1}\n"))
    proc = _make(folder, "-B", "harness")
    assert proc.returncode != 0 and "wmrsab_controller_step_xc_size" in proc.stderr


# ---------------------------------------------------------------- the step's guard (wmrsab_status)


def _raw(exported):
    """An ExportedController of the paper scenario at 1 ms (it builds the library) and its rows."""
    import numpy as np

    import wmrsab
    from wmrsab.exported import ExportedController
    from wmrsab.parameters import parameter_vector
    from wmrsab.reference import build

    sc = wmrsab.paper_scenario(controller={"period": 0.001})
    rows = np.loadtxt(exported / "replay.csv", delimiter=",", skiprows=2)
    return ExportedController(exported, parameter_vector(sc), build(sc)), rows


def _step(ctl, t, m, T_c=0.001, params=None):
    """wmrsab_step on the controller's own state: (status, the state's bytes after, the outputs)."""
    import ctypes

    for n, v in zip(ctl.measured, m):
        setattr(ctl._m, n, v)
    status = ctl._step(ctypes.byref(ctl._state), ctypes.byref(params or ctl.params), ctypes.byref(ctl.ref), t,
                       ctypes.byref(ctl._m), T_c, ctypes.byref(ctl._out))  # fmt: skip
    return status, bytes(ctl._state), [getattr(ctl._out, f) for f, _ in ctl._out._fields_]


def _start(ctl, row):
    ctl.initial_state({"x": row[1], "y": row[2], "theta": row[3]})


@pytest.mark.parametrize(
    "bad, status",
    [
        ({"m": 3, "value": float("nan")}, "WMRSAB_BAD_MEASUREMENT"),  # v
        ({"m": 0, "value": float("inf")}, "WMRSAB_BAD_MEASUREMENT"),  # x
        ({"m": 2, "value": float("-inf")}, "WMRSAB_BAD_MEASUREMENT"),  # theta
        ({"t": float("nan")}, "WMRSAB_BAD_TIME"),
        ({"t": "repeat"}, "WMRSAB_BAD_TIME"),
        ({"t": "back"}, "WMRSAB_BAD_TIME"),
        ({"T_c": 0.0}, "WMRSAB_BAD_PERIOD"),
        ({"T_c": -0.001}, "WMRSAB_BAD_PERIOD"),
        ({"T_c": float("nan")}, "WMRSAB_BAD_PERIOD"),
        ({"gain": float("nan")}, "WMRSAB_BAD_OUTPUT"),
    ],
)
def test_a_bad_input_is_refused_the_state_kept_and_zero_volts_out(exported, bad, status):
    """Refused with its status, the state byte for byte as before, every output 0; the steps after
    are those of a run that never saw the bad sample (it used to poison the estimates for good)."""
    import copy

    import numpy as np

    from wmrsab.exported import STATUSES

    ctl, rows = _raw(exported)
    names = [n for n, _ in STATUSES]
    _start(ctl, rows[0])
    for row in rows[:50]:
        assert _step(ctl, row[0], row[1:6])[0] == 0
    before = bytes(ctl._state)
    t, m, T_c, params = rows[50][0], list(rows[50][1:6]), 0.001, None
    if "m" in bad:
        m[bad["m"]] = bad["value"]
    if bad.get("t") == "repeat":
        t = rows[49][0]
    elif bad.get("t") == "back":
        t = rows[40][0]
    elif "t" in bad:
        t = bad["t"]
    T_c = bad.get("T_c", T_c)
    if "gain" in bad:
        params = copy.copy(ctl.params)
        params.k3_1 = bad["gain"]
    got, after, out = _step(ctl, t, m, T_c, params)
    assert names[got] == status and after == before and out == [0.0] * len(out)
    resumed = [_step(ctl, row[0], row[1:6])[2] for row in rows[51:]]
    fresh, _ = _raw(exported)
    _start(fresh, rows[0])
    for row in rows[:50]:
        _step(fresh, row[0], row[1:6])
    skipped = [_step(fresh, row[0], row[1:6])[2] for row in rows[51:]]
    assert np.all(np.isfinite(resumed)) and resumed == skipped


def test_check_params_names_the_first_field_out_of_the_table_s_range(exported):
    import copy

    ctl, _ = _raw(exported)
    lib = ctl._lib
    import ctypes

    lib.wmrsab_param_name.restype = ctypes.c_char_p
    assert lib.wmrsab_check_params(ctypes.byref(ctl.params)) == 0
    for field, value in (("gamma_2", -1.0), ("kb", float("nan")), ("sat_on", 0.5), ("B_m", -1e-9), ("U_max", 0.0)):
        p = copy.copy(ctl.params)
        setattr(p, field, value)
        k = lib.wmrsab_check_params(ctypes.byref(p))
        assert k > 0 and lib.wmrsab_param_name(k - 1).decode() == field, (field, k)


@pytest.fixture(scope="module")
def long_run(tmp_path_factory):
    """The paper scenario's sampled loop at 10 ms over 300 s (every update a sample) and its export."""
    import wmrsab

    text = "[controller]\nperiod = 0.01\n[simulation]\nT = 300.0\nsample = 0.01\nh_max = 0.01\n"
    folder = _export(tmp_path_factory.mktemp("long"), text=text, name="long")
    sc = wmrsab.load(folder.parent / "long.toml")
    return folder, sc, wmrsab.simulate(sc)


@pytest.mark.parametrize("start_wrapped", [False, True])
def test_the_step_takes_the_heading_in_any_branch(long_run, start_wrapped):
    """theta wrapped to (-pi, pi] (as an IMU gives it), from a start given either way, over 300 s
    (the main start's heading crosses pi at once and the robot turns 4.8 times): the voltages of the
    simulation, which feeds theta unwrapped: within 1e-9 relative from the unwrapped start (the
    wrapped angles' rounding, amplified by the law: measured 1.9e-10), 1e-6 from the wrapped one (the
    controller's headings 2 pi lower, rounded otherwise: 8.4e-8). Without the unwrap the first
    crossing of pi is a 2 pi step of the heading error (|U| about 1.3e4 V, issue 32)."""
    import numpy as np

    from wmrsab.exported import ExportedController
    from wmrsab.parameters import parameter_vector
    from wmrsab.reference import build

    folder, sc, r = long_run
    ctl = ExportedController(folder, parameter_vector(sc), build(sc))
    theta = np.angle(np.exp(1j * r["theta"]))
    assert np.max(np.abs(np.diff(np.unwrap(theta)) - np.diff(r["theta"]))) < 1e-9
    assert np.ptp(r["theta"]) > 6 * np.pi  # the run leaves (-pi, pi] for good
    q0 = {"x": r["x"][0], "y": r["y"][0], "theta": theta[0] if start_wrapped else r["theta"][0]}
    xc = ctl.initial_state(q0)
    got = []
    for k in range(len(r.t) - 1):  # the last sample is at T: no update there
        m = [r["x"][k], r["y"][k], theta[k], r["v"][k], r["w"][k]]
        y, xc, _ = ctl.update(r.t[k], xc, np.array(m), 0.01)
        got.append(y[:2])
    got = np.array(got)
    want = np.c_[r["U1"], r["U2"]][: len(got)]
    err = np.max(np.abs(got - want) / (1 + np.abs(want)))
    assert err < (1e-6 if start_wrapped else 1e-9), err


def test_every_interface_field_states_its_unit_and_the_wheels_are_named(exported):
    """Units and conventions in the interface, from model.json: each field of the state, the
    parameters, the measurement and the output carries '[unit] meaning'; the header names the wheels."""
    import re

    header = (exported / "wmrsab_controller.h").read_text()
    assert "Motor 1 drives the left wheel, whose speed is (v - b w) / r_w" in header
    for struct in ("wmrsab_state", "wmrsab_params", "wmrsab_measurement", "wmrsab_output"):
        body = header.split(f"}} {struct};")[0].rsplit("typedef struct {", 1)[1]
        fields = [line for line in body.splitlines() if "wmrsab_real" in line]
        assert fields and all(re.search(r"/\* \[[^\]]+\] \S", line) for line in fields), struct
    assert "theta; /* [rad] robot heading, in any branch" in header
