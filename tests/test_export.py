"""`wmrsab export`: the discrete controller as dependency-free C that builds pedantically, carries
no allocation, and replays a simulated run to rounding (double) or within a stated error (single)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from conftest import run_cli

CORE = ("wmrsab_controller_increment", "wmrsab_reference_posture", "wmrsab_clock_frequency")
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


@pytest.mark.slow(reason="an export built under -Wall -pedantic and replayed")
def test_the_export_builds_pedantically_and_replays_the_simulation_to_rounding(exported):
    """Not bit for bit since the step keeps its values bounded (its clock within the period, the arc
    and whole turns taken out): the sums round otherwise than the simulation's (measured 1.7e-13)."""
    proc = _make(exported, "-B", "check")  # -B: rebuilt here, not the build the export measured
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "-std=c99 -Wall -Wextra -Werror -pedantic -O2" in proc.stdout
    assert "2001 steps, largest error of U and q_ref relative to 1 + |value|: " in proc.stdout
    assert float(proc.stdout.split("1 + |value|: ")[1].split()[0]) < 1e-12


def test_the_export_is_clean_under_address_and_undefined_behaviour_sanitizers(exported):
    proc = _make(exported, "sanitize")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "runtime error" not in proc.stderr and "ERROR: AddressSanitizer" not in proc.stderr


def test_the_controller_objects_need_nothing_but_libm(exported):
    assert _make(exported, "controller.o").returncode == 0
    nm = subprocess.run(
        ["nm", "-u", str(exported / "build" / "controller.o"), str(exported / "build" / "wmrsab_core.o")],
        capture_output=True,
        text=True,
    )
    undefined = {line.split()[-1] for line in nm.stdout.splitlines() if line.strip() and not line.endswith(":")}
    undefined -= set(CORE)  # the core, defined in the other object
    assert not undefined & {"malloc", "calloc", "realloc", "free", "printf", "fopen"}, undefined
    allowed = {"fmax", "fmin", "pow", "sincos", "sin", "cos", "sqrt", "tanh", "fabs", "exp", "atan2", "remainder", "fma",
               "floor", "memset"}  # fmt: skip
    assert undefined <= allowed


@pytest.mark.slow(reason="a single-precision export, its builds and its loops")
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
    from wmrsab import export_measure
    from wmrsab.scenario import paper_scenario

    # and on the analytic plant (software in the loop, the float step on its own state)
    sc = paper_scenario(controller={"period": 0.002}, simulation={"T": 20.0})
    builtin, sil = wmrsab.simulate(sc), wmrsab.simulate(sc, controller=out)
    assert sil.status == "ok" and abs(sil.indices["e1"] / builtin.indices["e1"] - 1) < 1e-5
    monkeypatch.setattr(export_measure, "SINGLE_TOLERANCE", 0.0)  # any move is then said, in one warning line
    with pytest.warns(RuntimeWarning, match=r"in single precision e\d moves by .* against the double"):
        export_measure.single_in_the_loop(paper_scenario(simulation={"T": 20.0}), out, 0.002)
    strict = _make(out, "-B", "check", "TOL=1e-12")
    assert strict.returncode != 0  # not within 1e-12: single precision
    own = _make(out, "check")  # the precision's own tolerance: 10 x the error measured at export
    assert own.returncode == 0, own.stdout + own.stderr
    error = float(own.stdout.split("1 + |value|: ")[1].split()[0])
    assert 1e-8 < error < 1e-2  # measured 1.8e-5 over 2 s at 2 ms (8.0e-5 before the step kept its values bounded)
    assert (
        info["replay_tolerance"] >= 10 * error
        and f"TOL ?= {info['replay_tolerance']:.2g}" in (out / "Makefile").read_text()
    )
    # float means float: the single build calls only float libm, and no double helper on the M4F
    assert _make(out, "controller.o").returncode == 0
    nm = subprocess.run(["nm", "-u", str(out / "build" / "controller.o"), str(out / "build" / "wmrsab_core.o")], capture_output=True,
                        text=True)  # fmt: skip
    undefined = {line.split()[-1] for line in nm.stdout.splitlines() if line.strip() and not line.endswith(":")}
    undefined -= {*CORE, "memset"}
    assert undefined and all(name.endswith("f") for name in undefined), undefined
    if shutil.which("arm-none-eabi-gcc"):
        assert _make(out, "m4").returncode == 0
        arm = subprocess.run(["arm-none-eabi-nm", "-u", str(out / "build" / "wmrsab_core.m4.o"),
                              str(out / "build" / "wmrsab_controller.m4.o")], capture_output=True, text=True)  # fmt: skip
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
    assert float(readme.split("relative to 1 + |value|: ")[1].split()[0]) < 1e-12
    assert "worst" in readme.split("step time: median")[1].splitlines()[0]  # the slowest of any replay too


@pytest.mark.skipif(not shutil.which("arm-none-eabi-gcc"), reason="no arm-none-eabi-gcc (Debian: gcc-arm-none-eabi)")
def test_the_export_cross_compiles_for_a_cortex_m4f_and_states_size_and_stack(exported):
    proc = _make(exported, "m4")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "wmrsab_core.m4.o" in proc.stdout and "wmrsab_step" in proc.stdout
    readme = (exported / "README.md").read_text()
    assert "Cortex-M4F" in readme
    # the chain's total, and every call outside the export: a double build on the M4F needs libgcc's soft float
    chain = readme.split("- stack, the deepest chain from wmrsab_step (-fcallgraph-info): ")[1].splitlines()[0]
    total = int(chain.split(" bytes")[0].replace(",", ""))
    parts = chain.split("(")[1].split(")")[0].split(" + ")
    assert parts[0].startswith("wmrsab_step ") and total == sum(
        int(p.rsplit(" ", 1)[1].replace(",", "")) for p in parts
    )
    calls = readme.split("- calls outside the export (arm-none-eabi-nm -u): ")[1].splitlines()[0].split(", ")
    assert "__aeabi_dmul" in calls and "memset" in calls and "sin" in calls


def test_the_stack_chain_is_the_deepest_path_of_the_call_graph(tmp_path):
    """stack_chain on a hand-made graph: step (100) calls a (40, which calls c: 70) and b (90): the
    deepest chain is step, a, c = 210 bytes (b's 90 is shallower than a + c); libm's frame unknown."""
    # (a mutant summing every callee instead of the deepest gives 300; one stopping at step's own, 100)
    from wmrsab.export import stack_chain

    def node(title, n=None):
        label = f"{title}\\nf.c:1:1" + (f"\\n{n} bytes (static)" if n is not None else "")
        return f'node: {{ title: "{title}" label: "{label}" }}\n'

    def edge(a, b):
        return f'edge: {{ sourcename: "{a}" targetname: "{b}" }}\n'

    (tmp_path / "build").mkdir()
    (tmp_path / "build" / "x.m4.ci").write_text(
        node("wmrsab_step", 100) + node("f.c:a", 40) + node("b", 90) + node("sinf") + edge("wmrsab_step", "f.c:a")
        + edge("wmrsab_step", "b") + edge("f.c:a", "c") + edge("b", "sinf")
    )  # fmt: skip
    (tmp_path / "build" / "y.m4.ci").write_text(node("c", 70))
    total, chain, outside = stack_chain(tmp_path)
    assert (total, chain) == (210, [("wmrsab_step", 100), ("a", 40), ("c", 70)])
    assert outside == ["sinf"]  # below b, off the deepest chain: said, not counted


@pytest.mark.slow(reason="the MuJoCo plant twice")
def test_the_mujoco_plant_runs_the_exported_c_as_the_built_in_step(tmp_path):
    """Software in the loop: the export's own C (init, step, its params.h) at the same period gives
    the built-in controller's run, every sample of every series, to rounding in double precision
    (not bit for bit: the step's bounded sums round otherwise)."""
    pytest.importorskip("mujoco")
    import numpy as np

    import wmrsab
    from wmrsab.export import export
    from wmrsab.mujoco.sim import run

    sc = wmrsab.paper_scenario(controller={"period": 0.002}, simulation={"T": 10.0})
    export(sc, tmp_path / "ctrl")
    built_in, exported = run(sc), run(sc, controller=tmp_path / "ctrl")
    assert built_in.status == exported.status == "ok"
    assert all(abs(exported.indices[k] / v - 1) < 1e-9 for k, v in built_in.indices.items())
    assert all(np.allclose(built_in[c], exported[c], rtol=1e-9, atol=1e-9) for c in built_in.columns)
    other = wmrsab.paper_scenario(controller={"period": 0.002}, simulation={"T": 10.0}, gains={"k3": 35.0})
    with pytest.raises(wmrsab.ScenarioError, match="other parameters than this scenario"):
        run(other, controller=tmp_path / "ctrl")


def test_the_analytic_sampled_loop_runs_the_exported_c_as_the_built_in_step(exported, tmp_path):
    """The compiled driver calls the export's wmrsab_step instead of the built-in step: the whole
    paper run at 1 kHz (100 s) is the same to rounding, every sample of every series (the indices
    measured within 2.2e-13 relative; the loop's feedback keeps the rounding from growing)."""
    import numpy as np

    import wmrsab

    sc = wmrsab.paper_scenario(controller={"period": 0.001})
    built_in, sil = wmrsab.simulate(sc), wmrsab.simulate(sc, controller=exported)
    assert built_in.status == sil.status == "ok"
    assert all(abs(sil.indices[k] / v - 1) < 1e-11 for k, v in built_in.indices.items()), sil.indices
    assert all(np.allclose(built_in[c], sil[c], rtol=1e-9, atol=1e-9) for c in built_in.columns)


def test_controller_is_refused_without_a_period_and_for_a_folder_that_is_no_export(tmp_path, exported):
    proc = run_cli("simulate", "--controller", exported, "--out", tmp_path / "o")
    assert proc.returncode == 2 and "controller.period > 0" in proc.stderr.strip().splitlines()[-1]
    pytest.importorskip("mujoco")
    proc = run_cli("simulate", "--plant", "mujoco", "--controller", tmp_path, "--out", tmp_path / "o")
    assert proc.returncode == 2 and "not an export folder" in proc.stderr.strip().splitlines()[-1]


def _with(**changes):
    return lambda text: json.dumps({**json.loads(text), **changes})


@pytest.mark.parametrize(
    "change, needle",
    [
        (lambda text: "{not json", "damaged, not JSON"),
        (lambda text: "[]", "damaged, the file: must be object"),
        (_with(precision="quad"), "precision: must be one of double, single, got 'quad'"),
        (_with(params="p"), "params: must be array"),
        (_with(complete=False), "complete: must be True, got False"),  # an export that failed or was stopped
        (_with(precision="single"), "is not a single build"),  # forged: it segfaulted the loop
    ],
)
def test_damaged_or_forged_export_metadata_is_one_line_and_exit_2(tmp_path, exported, change, needle):
    folder = tmp_path / "copy"
    shutil.copytree(exported, folder)
    marker = folder / "wmrsab-export.json"
    marker.write_text(change(marker.read_text()))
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
@pytest.mark.slow(reason="an export and a replay per path shape")
def test_a_path_exports_its_reference_generator_and_replays_to_rounding(tmp_path, example):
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
    assert float(proc.stdout.split("1 + |value|: ")[1].split()[0]) < 1e-12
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
    assert f"#define WMRSAB_CORE_CONTROLLER_INCREMENT_XC {n}\n" in text
    core.write_text(text.replace(f"_CONTROLLER_INCREMENT_XC {n}\n", f"_CONTROLLER_STEP_XC {n + 1}\n"))
    proc = _make(folder, "-B", "harness")
    assert proc.returncode != 0 and "wmrsab_controller_increment_xc_size" in proc.stderr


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
    """wmrsab_step on the controller's own state at step k = t / T_c (or k given as an int): (status,
    the state's bytes after, the outputs)."""
    import ctypes

    for n, v in zip(ctl.measured, m):
        setattr(ctl._m, n, v)
    k = t if isinstance(t, int) else round(t / 0.001)
    status = ctl._step(ctypes.byref(ctl._state), ctypes.byref(params or ctl.params), ctypes.byref(ctl.ref), k,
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
    for field, value in (("gamma_2", -1.0), ("kb", float("nan")), ("sat_on", 0.5), ("eps_s", -1e-9), ("U_max", 0.0)):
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


def _voltages(folder, sc, r, theta, theta0):
    """U from the export fed the run's measurements with the heading theta, from the start theta0."""
    import numpy as np

    from wmrsab.exported import ExportedController
    from wmrsab.parameters import parameter_vector
    from wmrsab.reference import build

    ctl = ExportedController(folder, parameter_vector(sc), build(sc))
    xc = ctl.initial_state({"x": r["x"][0], "y": r["y"][0], "theta": theta0})
    got = []
    for k in range(len(r.t) - 1):  # the last sample is at T: no update there
        m = [r["x"][k], r["y"][k], theta[k], r["v"][k], r["w"][k]]
        y, xc, _ = ctl.update(r.t[k], xc, np.array(m), 0.01)
        got.append(y[:2])
    return np.array(got)


@pytest.mark.parametrize("start_wrapped", [False, True])
def test_the_step_takes_the_heading_in_any_branch(long_run, start_wrapped):
    """theta wrapped to (-pi, pi] (as an IMU gives it), from a start given either way, over 300 s
    (the main start's heading crosses pi at once and the robot turns 4.8 times): the voltages the
    export gives the unwrapped heading, within 1e-6 relative (the wrapped angles' rounding, 4e-15 rad,
    grows through the chain of integrators e -> z1 -> Theta_hat_0 (a gain of about gamma t^2 / 2):
    measured 2.0e-8 and 6.5e-8), and the simulation's within 1e-5 (the export's bounded sums round
    otherwise than the simulation's growing ones, through the same chain: measured 1.5e-7). Without the unwrap the first crossing of pi is a 2 pi
    step of the heading error (|U| about 1.3e4 V, issue 32)."""
    import numpy as np

    folder, sc, r = long_run
    theta = np.angle(np.exp(1j * r["theta"]))
    assert np.max(np.abs(np.diff(np.unwrap(theta)) - np.diff(r["theta"]))) < 1e-9
    assert np.ptp(r["theta"]) > 6 * np.pi  # the run leaves (-pi, pi] for good
    unwrapped = _voltages(folder, sc, r, r["theta"], r["theta"][0])
    got = _voltages(folder, sc, r, theta, theta[0] if start_wrapped else r["theta"][0])
    err = np.max(np.abs(got - unwrapped) / (1 + np.abs(unwrapped)))
    assert err < 1e-6, err
    want = np.c_[r["U1"], r["U2"]][: len(got)]
    assert np.max(np.abs(unwrapped - want) / (1 + np.abs(want))) < 1e-5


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


# ---------------------------------------------------------------- hours in single precision (issue 32, item 3)


def _single(tmp_path_factory, period: float, T: float, name: str) -> Path:
    """A single-precision export of the paper scenario at this period (its own check over T)."""
    pytest.importorskip("mujoco")  # the single export measures itself in the MuJoCo loop
    text = f"[controller]\nperiod = {period!r}\n[simulation]\nT = {T!r}\n"
    return _export(tmp_path_factory.mktemp(name), "--precision", "single", text=text, name=name)


@pytest.fixture(scope="module")
def single_10ms(tmp_path_factory):
    return _single(tmp_path_factory, 0.01, 20.0, "single10")


@pytest.mark.slow(reason="an hour of simulated time at 10 ms in float")
def test_single_precision_holds_its_indices_for_an_hour(single_10ms):
    """The float step on the analytic plant for 1 h at 10 ms (software in the loop, its own state):
    the indices over the last tenth within 1 % of the built-in double controller's (measured 2.8e-3 at
    most, on e4 from 0.1 s samples of a chattering signal; e1 4.5e-5). Before the step kept its values bounded, float time stopped telling 10 ms steps apart
    after 23 h, and e1 had grown x34 by 3,000 s (issue 32). nox -s export runs 8 h at 1 ms."""
    import wmrsab
    from wmrsab.result import window_indices

    sc = wmrsab.paper_scenario(controller={"period": 0.01}, simulation={"T": 3600.0, "sample": 0.1, "h_max": 0.01})
    built_in, single = wmrsab.simulate(sc), wmrsab.simulate(sc, controller=single_10ms)
    assert built_in.status == single.status == "ok"
    want, got = window_indices(built_in, 3240.0), window_indices(single, 3240.0)
    moved = {k: abs(got[k] / want[k] - 1) for k in want}
    assert max(moved.values()) < 0.01, moved


def test_the_float_step_keeps_every_value_bounded_and_the_arc_exact(single_10ms):
    """After 1,000 s (200 m, 1.6 turns of the reference): the clock within one period, the arc out of
    h_d1 and h1_odo, the headings within (-pi, pi]; the odometry's whole arc (arc_base + its
    compensation + h1_odo) within 1 mm of the double simulation's (without the compensation 2.2 mm
    off, measured on that mutant; the issue measured the old float arc 1.85 m off at 3,000 s)."""
    import math

    import numpy as np

    import wmrsab
    from wmrsab.exported import ExportedController
    from wmrsab.parameters import parameter_vector
    from wmrsab.reference import build

    sc = wmrsab.paper_scenario(controller={"period": 0.01}, simulation={"T": 1000.0, "sample": 0.01, "h_max": 0.01})
    r = wmrsab.simulate(sc)
    ctl = ExportedController(single_10ms, parameter_vector(sc), build(sc))
    xc = ctl.initial_state({"x": r["x"][0], "y": r["y"][0], "theta": r["theta"][0]})
    for k in range(len(r.t) - 1):
        xc = ctl.update(r.t[k], xc, np.array([r[n][k] for n in ctl.measured]), 0.01)[1]
    st = ctl._state
    arc = float(st.arc_base) + float(st.arc_base_lo)
    assert abs(arc - r["h1_odo"][-1]) < 1e-3 and r["h1_odo"][-1] > 190, (arc, r["h1_odo"][-1])
    assert 0 <= st.tau < 2 * math.pi / 0.1 and st.k_last == len(r.t) - 2
    assert st.h1_odo == 0 and abs(st.h_d1) < 1.0
    # the robot's heading is 100 rad on: the measured one within (-pi, pi], the others a tracking error off it
    assert abs(st.theta_unwrapped) <= math.pi + 1e-6 and r["theta_ref"][-1] > 100
    assert all(abs(getattr(st, n)) < 2 * math.pi for n in ("h_d2", "theta_ref_prev"))


@pytest.mark.smoke
def test_a_skipped_period_advances_the_clock_by_its_own_k(exported):
    """k, not a time: periods 0..49, then 52 (two missed): q_ref is the generator's at 52 T_c."""
    ctl, rows = _raw(exported)
    _start(ctl, rows[0])
    for k in range(50):
        assert _step(ctl, k, rows[k][1:6])[0] == 0
    status, _, out = _step(ctl, 52, rows[52][1:6])
    names = [f for f, _ in ctl._out._fields_]
    got = [out[names.index(n)] for n in ctl.reference]
    import math

    want = rows[52][6:9]
    assert status == 0 and abs(got[0] - want[0]) < 1e-12 and abs(got[1] - want[1]) < 1e-12
    assert abs(math.remainder(got[2] - want[2], 2 * math.pi)) < 1e-12
    assert _step(ctl, 52, rows[52][1:6])[0] != 0  # the same k again: refused (WMRSAB_BAD_TIME)


def test_window_indices_are_the_run_s_own_over_the_whole_run():
    """window_indices from 0 at samples every update is the driver's trapezoid over the updates."""
    import wmrsab
    from wmrsab.result import window_indices

    sc = wmrsab.paper_scenario(controller={"period": 0.01}, simulation={"T": 20.0, "sample": 0.01, "h_max": 0.01})
    r = wmrsab.simulate(sc)
    got = window_indices(r, 0.0)
    assert all(abs(got[k] / r.indices[k] - 1) < 1e-12 for k in got), (got, r.indices)
    late = window_indices(r, 18.0)
    assert all(late[k] < got[k] for k in got)  # the start's large errors are out of the last tenth


def test_the_parameter_struct_holds_only_what_the_controller_reads(exported):
    """wmrsab_params is model.json's controller.params (36 of the 68): no robot, motor or disturbance
    field; and no value of a left-out one changes the exported functions' outputs (seeded points)."""
    import casadi as ca
    import numpy as np

    from wmrsab._runtime.generated import load_model, model_json

    spec = model_json()["controller"]
    header = (exported / "wmrsab_controller.h").read_text()
    body = header.split("} wmrsab_params;")[0].rsplit("typedef struct {", 1)[1]
    fields = [line.split()[1].rstrip(";") for line in body.splitlines() if "wmrsab_real" in line]
    assert fields == spec["params"] and not {"m_c", "R_m", "L_m", "a1_1", "w_dist", "mu"} & set(fields)
    model = load_model()
    names = list(model.params)
    out_of_struct = [i for i, n in enumerate(names) if n not in fields]
    assert len(out_of_struct) >= 30
    rng = np.random.default_rng(3)
    for fn in (spec["increment"], spec["generator"]["function"], spec["generator"]["clock_frequency"]):
        f = ca.Function.load(str(model.root / "casadi" / f"{fn}.casadi"))
        args = [rng.uniform(0.2, 1.5, f.size1_in(i)) for i in range(f.n_in())]
        base = [np.asarray(v) for v in f(*args)] if f.n_out() > 1 else [np.asarray(f(*args))]
        moved = [a.copy() for a in args]
        moved[f.index_in("p")][out_of_struct] *= 3.0
        again = [np.asarray(v) for v in f(*moved)] if f.n_out() > 1 else [np.asarray(f(*moved))]
        assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(base, again)), fn


def test_the_exported_sensor_model_is_the_simulation_s(tmp_path):
    """wmrsab_sensors.h (the optional measurement path) against the simulation's sensor (driver.c
    through Sensor): encoder counts of 81,920 per wheel turn and odometry, 60 updates of seeded
    wheel angles and poses; the same measurement to the last bit (double). It builds pedantically."""
    import ctypes
    import math

    import numpy as np

    from wmrsab._runtime.controller import Sensor

    text = '[controller]\nperiod = 0.01\ncounts = 81920\npose = "odometry"\n'
    out = _export(tmp_path, text=text, name="sensed")
    (out / "sensed.c").write_text(
        '#include "wmrsab_sensors.h"\n'
        "int measure(void* mem, long k, double T_c, const double* pose, const long* counts, double* m);\n"
        "int measure(void* mem, long k, double T_c, const double* pose, const long* counts, double* m) {\n"
        "  wmrsab_sensor_measure(WMRSAB_SENSOR_CONFIG, (wmrsab_sensor_memory*)mem, k, T_c, pose, counts, 0, 0, m);\n"
        "  return (int)sizeof(wmrsab_sensor_memory);\n}\n"
    )
    lib_path = out / "libsensed.so"
    cmd = ["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-shared", "-fPIC", "-o",
           str(lib_path), str(out / "sensed.c"), "-lm"]  # fmt: skip
    built = subprocess.run(cmd, capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    lib = ctypes.CDLL(str(lib_path))
    D = ctypes.POINTER(ctypes.c_double)
    lib.measure.argtypes = [ctypes.c_void_p, ctypes.c_long, ctypes.c_double, D, ctypes.POINTER(ctypes.c_long), D]
    mem = ctypes.create_string_buffer(64)
    import wmrsab

    sc = wmrsab.paper_scenario(controller={"period": 0.01, "counts": 81920, "pose": "odometry"})
    settings = np.array([81920.0, 1.0, sc.robot.r_w, sc.robot.b])
    sim = Sensor(settings, None, 0.01)
    rng = np.random.default_rng(5)
    phi = np.zeros(2)
    for k in range(60):
        phi += rng.uniform(0.05, 0.2, 2)
        pose = rng.uniform(-1, 1, 3)
        want = sim(k, pose, phi.copy(), np.zeros(2)).copy()
        counts = (ctypes.c_long * 2)(*(math.floor(a * 81920 / (2 * math.pi)) for a in phi))
        m = np.zeros(5)
        lib.measure(mem, k, 0.01, pose.ctypes.data_as(D), counts, m.ctypes.data_as(D))
        assert np.array_equal(m, want), (k, m, want)


# ---------------------------------------------------------------- processor in the loop (issue 32, item 6)


def _pil_or_skip():
    from wmrsab.pil import missing_tools

    why = missing_tools()
    if why:
        pytest.skip(why)


@pytest.fixture(scope="module")
def single_1khz(tmp_path_factory):
    return _single(tmp_path_factory, 0.001, 5.0, "single1k")


@pytest.mark.slow(reason="QEMU runs the step on an emulated Cortex-M4F")
def test_the_paper_scenario_runs_at_1khz_with_the_step_on_an_emulated_cortex_m4f(single_1khz):
    """PIL: the paper scenario (100 s at 1 kHz) with the float step on QEMU's mps2-an386, the plant
    here: the indices within SINGLE_TOLERANCE (1 %) of the host's float build (measured 1.7e-7), and
    the step's cost in instructions (measured median 4,520, at most 4,880)."""
    _pil_or_skip()
    import wmrsab
    from wmrsab.export import SINGLE_TOLERANCE

    sc = wmrsab.paper_scenario(controller={"period": 0.001})
    host, board = wmrsab.simulate(sc, controller=single_1khz), wmrsab.simulate(sc, controller=single_1khz, pil=True)
    assert host.status == board.status == "ok"
    moved = {k: abs(board.indices[k] / host.indices[k] - 1) for k in ("e1", "e2", "e3", "e4")}
    assert max(moved.values()) < SINGLE_TOLERANCE, moved
    n = board.extra["pil_instructions"]
    assert n["steps"] == 100_001 and 1_000 < n["median"] <= n["max"] < 100_000, n
    assert "instructions per step (median)" in (single_1khz / "README.md").read_text()


def test_pil_from_the_command_line_and_its_refusals(single_1khz, tmp_path):
    _pil_or_skip()
    f = tmp_path / "short.toml"
    f.write_text("[controller]\nperiod = 0.001\n[simulation]\nT = 1.0\n")
    proc = run_cli("simulate", "--scenario", f, "--controller", single_1khz, "--pil", "--out", tmp_path / "o")
    assert proc.returncode == 0, proc.stderr
    assert "on the emulated Cortex-M4F:" in proc.stdout and "instructions per step (median)" in proc.stdout
    proc = run_cli("simulate", "--scenario", f, "--pil", "--out", tmp_path / "o2")
    assert proc.returncode == 2 and "--pil: give --controller DIR" in proc.stderr.strip().splitlines()[-1]
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("keep, needle", [(2, "holds no step"), (1500, "holds 1498 of its 2001 steps")])
def test_a_replay_cut_short_or_empty_fails_make_check(exported, tmp_path, keep, needle):
    """The replay says how many steps it holds: make check fails on a file cut short (it passed on
    whatever rows were left, and on none)."""
    folder = tmp_path / "cut"
    shutil.copytree(exported, folder)
    lines = (folder / "replay.csv").read_text().splitlines(keepends=True)
    (folder / "replay.csv").write_text("".join(lines[:keep]))
    proc = _make(folder, "check")
    assert proc.returncode != 0 and needle in proc.stderr, proc.stderr


def test_the_readme_s_firmware_main_loop_compiles(exported, tmp_path):
    """The export README's main loop, as printed, with the board's functions declared: it builds
    with the harness's pedantic flags (a doc that drifts from the interface fails here), the firmware
    guide shows it, and a double build's period is a double (a float literal told the step
    0.00100000005 s)."""
    readme = (exported / "README.md").read_text()
    block = readme.split("A firmware main loop", 1)[1].split("\n\n", 1)[1].split("\n\n`wmrsab_step` returns")[0]
    code = "\n".join(line[4:] for line in block.splitlines())
    stubs = (
        '#include "wmrsab_controller.h"\nenum { LEFT, RIGHT };\n'
        "void read_pose(wmrsab_real* x, wmrsab_real* y, wmrsab_real* theta);\n"
        "void read_encoders(long* left, long* right);\nvoid set_pwm(int motor, wmrsab_real duty);\n"
        "wmrsab_real supply_voltage(void);\nint control_start(void);\nvoid control_tick(unsigned long k);\n"
    )
    page = (Path(__file__).parents[1] / "docs" / "firmware.md").read_text()
    assert "#define T_C 0.001 " in block
    assert block in page, "docs/firmware.md does not show the export's main loop (1 ms, double)"
    (tmp_path / "main_loop.c").write_text(stubs + code + "\n")
    proc = subprocess.run(
        ["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c", "-o", str(tmp_path / "m.o"),
         "-I", str(exported), str(tmp_path / "main_loop.c")], capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr + code


def test_a_refused_step_is_one_named_error_on_the_host_and_on_the_board(exported, single_1khz):
    """A NaN measurement in the loops' update: StepRefused naming the status, from the host build and
    (where QEMU is) from the emulated board, whose session then goes on."""
    import numpy as np

    from wmrsab.exported import StepRefused

    ctl, rows = _raw(exported)
    ctl.initial_state({"x": rows[0][1], "y": rows[0][2], "theta": rows[0][3]})
    bad = np.array([rows[0][1], rows[0][2], rows[0][3], float("nan"), 0.0])
    with pytest.raises(
        StepRefused, match="the exported controller refused the step at t = 0 s: WMRSAB_BAD_MEASUREMENT"
    ):
        ctl.update(0.0, np.zeros(0), bad, 0.001)
    from wmrsab.pil import PilController, missing_tools

    if missing_tools():
        return
    import wmrsab
    from wmrsab.parameters import parameter_vector
    from wmrsab.reference import build

    sc = wmrsab.paper_scenario(controller={"period": 0.001})
    board = PilController(single_1khz, parameter_vector(sc), build(sc))
    try:
        board.initial_state({"x": rows[0][1], "y": rows[0][2], "theta": rows[0][3]})
        with pytest.raises(StepRefused, match="the board refused the step at t = 0 s: WMRSAB_BAD_MEASUREMENT"):
            board.update(0.0, np.zeros(0), bad, 0.001)
        y, _, _ = board.update(0.0, np.zeros(0), rows[0][1:6], 0.001)  # the same k again, now valid
        assert np.all(np.isfinite(y))
    finally:
        board.close()


def test_an_export_that_failed_can_be_exported_over(tmp_path, monkeypatch):
    """A failed or stopped export used to leave a folder without its marker, which every later export
    into it refused ("exists and is not an export folder"); it now says complete: false."""
    from wmrsab import export as export_module
    from wmrsab.scenario import Scenario, with_changes

    def broken(*args, **kwargs):
        raise RuntimeError("stopped here")

    monkeypatch.setattr(export_module, "reference_h", broken)
    sc = with_changes(Scenario(), {"controller": {"period": 0.002}})
    for _ in range(2):  # the second meets the same fault, not a refusal of the folder
        with pytest.raises(RuntimeError, match="stopped here"):
            export_module.export(sc, tmp_path / "e")
    assert json.loads((tmp_path / "e" / "wmrsab-export.json").read_text())["complete"] is False


BUILD_OUTPUTS = {".o", ".so", ".su", ".ci", ".elf"}


def test_build_outputs_go_to_build_and_the_top_holds_the_sources(exported, tmp_path):
    """make's targets and the software-in-the-loop build write only under build/ (the folder mixed
    the harness binary, *.m4.o and *.su with its sources); make clean removes them."""
    folder = tmp_path / "ctrl"
    shutil.copytree(exported, folder)
    shutil.rmtree(folder / "build", ignore_errors=True)  # what the export itself built there
    exported = folder
    targets = ["harness", "controller.o"] + (["m4"] if shutil.which("arm-none-eabi-gcc") else [])
    for target in targets:
        proc = _make(exported, target)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    _raw(exported)  # the software-in-the-loop controller: builds build/libwmrsab_controller.so
    top = {p.name for p in exported.iterdir()}
    assert not {n for n in top if Path(n).suffix in BUILD_OUTPUTS or n in {"harness", "harness-san", "sil.c"}}, top
    built = {p.name for p in (exported / "build").iterdir()}
    assert {"harness", "controller.o", "wmrsab_core.o", "libwmrsab_controller.so", "sil.c"} <= built, built
    if "m4" in targets:
        assert {"wmrsab_core.m4.o", "wmrsab_core.m4.su", "wmrsab_core.m4.ci"} <= built, built
    assert _make(exported, "clean").returncode == 0 and not (exported / "build").exists()
