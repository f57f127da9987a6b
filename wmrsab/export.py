"""`wmrsab export`: the verified discrete controller (derive/sampled.py) as dependency-free C.

The folder holds CasADi's generated core (`controller_increment`, `reference_posture`,
`clock_frequency`: only `<math.h>`, no allocation, no globals but read-only tables), a thin written
interface with named structs (`wmrsab_controller.h`) that keeps every value bounded for hours, the
parameters the controller reads (`params.h`), the trajectory (`reference.h`), the sensor model
(`wmrsab_sensors.h`), a replay of a simulated run (`replay.csv`, every update), `harness.c`, which
steps the exported controller through the replay and checks U against the simulation, the
processor-in-the-loop program (`pil/`, wmrsab.pil), a Makefile and a README. Every size and name
comes from generated/model.json.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab.errors import ScenarioError, WmrsabError
from wmrsab.export_c import core, header, params_h, reference_h, sensors_h, source
from wmrsab.export_measure import SINGLE_TOLERANCE, measure, single_in_the_loop, stack_chain
from wmrsab.export_texts import HARNESS, MAKEFILE, REPLAY_T, readme
from wmrsab.exported import MARKER, PRECISIONS, state_reals

# make check's default tolerance per precision (the replay is the double-precision simulation's):
# double is the simulation's own arithmetic, to rounding (1.7e-13 measured); single is REPLAY_MARGIN
# times the error the export measured on this replay (1.8e-5 at 2 ms, 1.9e-5 at 1 ms on the paper
# scenario; 8.0e-5 and 5.7e-4 before the step kept its values bounded)
DOUBLE_REPLAY_TOLERANCE = 1e-12
REPLAY_MARGIN = 10.0
LARGE_TABLE_BYTES = 1_000_000  # reference.h's tables above this: said in one line


def export(sc: Any, out: Path, precision: str = "double") -> dict[str, Any]:
    """Write the discrete controller of sc as dependency-free C into out (docs/export.md lists every
    file), build and replay it where a compiler is there, and record what it measured.

    Args:
        sc: the scenario whose parameters, gains, trajectory and `controller.period` (> 0) the export
            carries (a tuned `best.toml` exports as it is).
        out: the folder (created; an earlier export in it is replaced, any other folder refused).
        precision: "double" or "single" (the C type of every value).

    Returns:
        What `wmrsab-export.json` records: precision, period, the parameters the step reads, the
        replay's error, the step's time, the Cortex-M4F build's size and stack.

    Raises:
        ScenarioError: a scenario without a period, or one the export cannot carry.
        WmrsabError: an out that is not an export folder.

    Example:
        >>> info = export(wmrsab.paper_scenario(controller={"period": 0.001}), Path("ctrl"))  # doctest: +SKIP
        >>> info["precision"]  # doctest: +SKIP
        'double'
    """
    import casadi as ca

    from wmrsab._runtime.generated import load_model, model_json
    from wmrsab.parameters import parameter_vector
    from wmrsab.plan import plan
    from wmrsab.sampled import check_sampled, is_sampled, simulate_sampled

    if precision not in PRECISIONS:
        raise ScenarioError(f"--precision: one of {', '.join(PRECISIONS)}, got {precision!r}")
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / MARKER).is_file())):
        raise WmrsabError(f"--out {out}: exists and is not an export folder (no {MARKER}); use another")
    period = sc.controller.period if is_sampled(sc) else 0.002
    from wmrsab.scenario import entry, with_changes
    from wmrsab.validation import SENSOR_KEYS, default_of

    # the step is the same whatever the robot's sensors and latency: the replay runs exact states, no delay
    exact = {k: default_of(entry("controller", k)) for k in (*SENSOR_KEYS, "delay")}
    check_sampled(with_changes(sc, {"controller": {**exact, "period": period}}))  # what the scenario's own keys allow
    replay_sc = with_changes(
        sc,
        {"controller": {**exact, "period": period}, "simulation": {"T": REPLAY_T, "sample": period, "h_max": period}},
    )
    check_sampled(replay_sc)
    model = load_model()
    spec = model_json()["controller"]
    names = (spec["increment"], spec["generator"]["function"], spec["generator"]["clock_frequency"])
    funcs = [ca.Function.load(str(model.root / "casadi" / f"{n}.casadi")) for n in names]
    sizes: dict[str, int] = {}
    for n in names:
        sig = model_json()["functions"][n]
        sizes.update(dict(sig["in"] + sig["out"]))
    core_params, params = tuple(model.params), tuple(spec["params"])
    if len(core_params) != sizes["p"] or not set(params) <= set(core_params) or any(f.sz_iw() != 0 for f in funcs):
        raise WmrsabError("export: the exported functions' parameters or integer work differ from model.json's")
    if tuple(spec["measured"][:3]) != ("x", "y", "theta"):
        raise WmrsabError("export: the harness takes q0 from the measured x, y, theta; model.json measures otherwise")
    out.mkdir(parents=True, exist_ok=True)
    # marked an export, unfinished, before anything else is written: an export that fails or is stopped
    # can be exported over, and --controller refuses it
    (out / MARKER).write_text(json.dumps({"precision": precision, "complete": False}, indent=1) + "\n")
    work = core(out, funcs, precision)
    sz_arg, sz_res = max(f.sz_arg() for f in funcs), max(f.sz_res() for f in funcs)
    from wmrsab.reference import build

    ref = build(sc)
    (out / "wmrsab_controller.h").write_text(header(spec, sizes, params, PRECISIONS[precision]))
    c_text = source(spec, sizes, params, work, sz_arg, sz_res, PRECISIONS[precision], core_params)
    (out / "wmrsab_controller.c").write_text(c_text)
    values = dict(zip(core_params, parameter_vector(sc, model)))
    (out / "params.h").write_text(params_h(sc, params, np.array([values[n] for n in params])))
    table_bytes = (4 if precision == "single" else 8) * (ref.breaks.size + ref.coefs.size + ref.pos_coefs.size)
    if table_bytes > LARGE_TABLE_BYTES:  # a long logged file: say so before the write takes minutes
        warnings.warn(
            f"export: the trajectory's {ref.n_pieces:,} spline pieces take {table_bytes / 1e6:.3g} MB of read-only "
            "tables in reference.h (a firmware target may not hold them; a shorter or resampled path is smaller)",
            RuntimeWarning,
            stacklevel=2,
        )
    (out / "reference.h").write_text(reference_h(sc, spec, ref))
    (out / "wmrsab_sensors.h").write_text(sensors_h(sc, precision))
    from wmrsab.pil import write_firmware

    write_firmware(out, spec, len(state_reals(spec)))
    fields = "\n".join(f"    m.{n} = (wmrsab_real)v[{1 + i}];" for i, n in enumerate(spec["measured"]))
    checked = [f"out.{n}" for n in (*spec["reference"], "U1", "U2", "U1_raw", "U2_raw")]
    got = "\n".join(f"    got[{i}] = (double){c};" for i, c in enumerate(checked))
    harness = HARNESS.replace("@FIELDS@", fields).replace("@CHECKED@", got)
    harness = harness.replace("@ANGLE@", str(spec["reference"].index("theta_ref")))
    (out / "harness.c").write_text(harness)
    _makefile(out, DOUBLE_REPLAY_TOLERANCE, "the simulation's own arithmetic (double)")
    (out / "README.md").write_text(readme(sc, spec, precision, period, ref))
    run = simulate_sampled(plan(replay_sc, ref), "compiled")  # the exported tables, which cover the replay's 2 s
    _write_replay(out / "replay.csv", run, spec, period)
    info = {
        "precision": precision, "period": period, "variant": sc.simulation.variant, "shape": sc.reference.shape,
        "path_pieces": ref.n_pieces, "replay_status": run.status, "params": list(params), "complete": True,
    }  # fmt: skip
    # its sources are whole from here on (the loops below run them); the measurements follow
    (out / MARKER).write_text(json.dumps(info, indent=1) + "\n")
    info["measured"] = measure(out)
    error = info["measured"].get("replay_error")
    if precision == "single" and error is not None:
        tol = _round_up(max(REPLAY_MARGIN * error, DOUBLE_REPLAY_TOLERANCE))
        _makefile(out, tol, f"{REPLAY_MARGIN:g} times the error of float measured at export ({error:.2e})")
        info["replay_tolerance"] = tol
    from wmrsab.pil import pil_in_the_loop

    info["pil"] = pil_in_the_loop(replay_sc, out)  # the replay's 2 s with the step on the emulated board
    info["measured"]["lines"].append(info["pil"]["line"])
    if precision == "single":
        info["single_in_the_loop"] = single_in_the_loop(sc, out, period)
        info["measured"]["lines"].append(info["single_in_the_loop"]["line"])
    with (out / "README.md").open("a") as fh:
        fh.write("\n## Measured at export, on the exporting machine\n\n" + "\n".join(info["measured"]["lines"]) + "\n")
    (out / MARKER).write_text(json.dumps(info, indent=1) + "\n")
    return info


def _round_up(x: float) -> float:
    """x rounded up to two significant digits (a tolerance never below what it bounds)."""
    import math

    scale = 10.0 ** (math.floor(math.log10(x)) - 1)
    return math.ceil(x / scale * (1 - 1e-12)) * scale


def _makefile(out: Path, tol: float, why: str) -> None:
    from wmrsab.pil import MAKE_TARGET

    (out / "Makefile").write_text(MAKEFILE.replace("@TOL@", f"{tol:.2g}").replace("@TOL_WHY@", why) + MAKE_TARGET)


def _write_replay(path: Path, r: Any, spec: dict, period: float) -> None:
    cols = [*spec["measured"], *spec["reference"], "U1", "U2", "U1_raw", "U2_raw"]
    table = np.column_stack([r.t, *(r[c] for c in cols)])
    if not np.all(np.isfinite(table)):
        raise WmrsabError("export: the replay run diverged; export a scenario that converges")
    with path.open("w") as fh:
        fh.write(f"# T_c = {period!r}, steps = {len(table)}\n{','.join(['t', *cols])}\n")
        np.savetxt(fh, table, delimiter=",", fmt="%.17g")


__all__ = ["SINGLE_TOLERANCE", "export", "measure", "single_in_the_loop", "stack_chain"]
