"""`wmrsab export`: the verified discrete controller (derive/sampled.py) as dependency-free C.

The folder holds CasADi's generated core of `controller_step` (only `<math.h>`, no allocation, no
globals but read-only tables), a thin written interface with named structs (`wmrsab_controller.h`),
the scenario's parameters (`params.h`), a replay of a simulated run (`replay.csv`, every update),
`harness.c`, which steps the exported controller through the replay and checks U against the
simulation, a Makefile and a README. Every size and name comes from generated/model.json.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab._runtime.inputs import POS_ORDER, PP_ORDER
from wmrsab.errors import ScenarioError, WmrsabError
from wmrsab.exported import COUNTERS, GUARD, MARKER, PRECISIONS, STATUSES, compensations

# make check's default tolerance per precision (the replay is the double-precision simulation's):
# double is the simulation's own arithmetic; single is REPLAY_MARGIN times the error the export
# measured on this replay (float's error grows as T_c shrinks: 8.0e-5 at 2 ms, 5.7e-4 at 1 ms,
# 5.6e-3 at 0.1 ms on the paper scenario)
DOUBLE_REPLAY_TOLERANCE = 1e-12
REPLAY_MARGIN = 10.0
LARGE_TABLE_BYTES = 1_000_000  # reference.h's tables above this: said in one line
REPLAY_T = 2.0  # s of the simulated run the replay holds (every update)


def _c_name(name: str) -> str:
    if not name.replace("_", "a").isalnum() or name[0].isdigit():
        raise WmrsabError(f"export: {name!r} is not a C identifier (rename it in derive/)")
    return name


def _field_notes() -> dict[str, str]:
    """'[unit] meaning' of every name the interface uses, from model.json (series and parameters)."""
    from wmrsab._runtime.generated import model_json

    m = model_json()
    notes = {n: f"[{v['unit']}] {v['meaning']}" for n, v in m["series"].items()}
    for e in m["parameters"]:
        for sym in e.get("symbols", []):
            notes.setdefault(sym, f"[{e['unit']}] {e['section']}.{e['key']}: {e['meaning']}")
    notes.update(GUARD_NOTES)
    for n, c in zip(m["controller"]["state"], compensations(m["controller"]["state"])):
        notes[c] = f"[{notes[n][1:].split(']')[0]}] {n}'s compensation (a compensated sum: what {n} cannot hold)"
    return notes


MEASURED_NOTES = {"theta": "[rad] robot heading, in any branch (wrapped to (-pi, pi] or unwrapped)"}
GUARD_NOTES = {
    "theta_ref_prev": "[rad] the reference generator's last heading (it unwraps atan2 next to it), less turns whole turns",
    "theta_unwrapped": "[rad] the last accepted measured heading, unwrapped (theta is read in any branch), less turns whole turns",
    "arc_base": "[m] the arc taken out of h_d1 and h1_odo (after every step): the odometry's arc is arc_base + arc_base_lo + h1_odo",
    "arc_base_lo": "[m] arc_base's compensation (a compensated sum: what arc_base cannot hold)",
    "turns": "[1] whole turns taken out of h_d2, theta_unwrapped and theta_ref_prev (they stay within (-pi, pi])",
    "tau": "[s] t_k of the last accepted step, less whole periods of the reference (2 pi / nu, when it has one)",
    "tau_lo": "[s] tau's compensation",
    "k_last": "[1] the last accepted step's k (t_k = k T_c)",
    "started": "[1] 1 once a step was accepted",
}
# 2 pi to twice the precision: subtracting HI then LO takes whole turns out without a drift
TWO_PI = {"double": ("6.283185307179586", "2.4492935982947064e-16"), "float": ("6.28318548f", "-1.74845553e-07f")}


def _struct(
    type_name: str, fields: tuple[str, ...], doc: str, overrides: dict[str, str] | None = None, typed=()
) -> str:
    notes = {**_field_notes(), **(overrides or {})}
    body = "".join(
        f"  {c_type} {_c_name(f)};" + (f" /* {notes[f].replace('*/', '* /')} */" if f in notes else "") + "\n"
        for f, c_type in (*((f, "wmrsab_real") for f in fields), *typed)
    )
    return f"/* {doc} */\ntypedef struct {{\n{body}}} {type_name};\n"


def _header(spec: dict, sizes: dict[str, int], params: tuple[str, ...], real: str) -> str:
    gen = spec["generator"]
    state = (*spec["state"], gen["carried"], *GUARD, *compensations(spec["state"]))
    statuses = ",\n".join(f"  {name} = {k} /* {why} */" for k, (name, why) in enumerate(STATUSES))
    from wmrsab._runtime.generated import model_json

    wheels = model_json()["wheel_convention"]
    return f"""/* wmrsab_controller.h: the discrete controller of derive/sampled.py and its reference generator
 * (derive/reference.py), exported by `wmrsab export`. Call wmrsab_init once, then wmrsab_step every
 * control period T_c. No allocation, no globals, no I/O; re-entrant (each robot its own
 * wmrsab_state). Only <math.h>. */
#ifndef WMRSAB_CONTROLLER_H
#define WMRSAB_CONTROLLER_H
/* Wheels and motors: {wheels}. Motor 1 drives the left wheel, whose speed is (v - b w) / r_w; motor 2
 * the right, (v + b w) / r_w. Units are SI, in [brackets] beside each field. */

typedef {real} wmrsab_real;

#define WMRSAB_N_STATE {sizes["xc"]}
#define WMRSAB_N_MEASURED {sizes["m"]}
#define WMRSAB_N_REFERENCE {sizes["q_ref"]}
#define WMRSAB_N_PATH {sizes["d"]}
#define WMRSAB_N_POSITION {sizes["p_pos"]}
#define WMRSAB_N_PARAMS {len(params)} /* the parameters the controller reads (model.json controller.params) */
#define WMRSAB_N_CORE_PARAMS {sizes["p"]} /* the core's parameter vector: those, and the simulation's own (0 here) */
#define WMRSAB_N_OUTPUTS {sizes["y"]}
#define WMRSAB_PP_ORDER {PP_ORDER} /* coefficients per piece of each path derivative (highest power first) */
#define WMRSAB_POS_ORDER {POS_ORDER} /* and of each position component */

{_struct("wmrsab_state", state, "the controller's own state: its integrators (forward Euler; h_d1 and h1_odo less arc_base, h_d2 less turns whole turns), the reference generator's last heading, and the step's own: the last accepted heading, what keeps float exact for hours, and the last accepted step", typed=COUNTERS)}
{_struct("wmrsab_params", params, "the parameters and gains the controller reads (params.h holds the scenario's); the robot's, the motors' and the disturbances' are the simulation's: no value of theirs changes an output")}
/* the trajectory: its start q_ref(0) and, for a path given as data (waypoints, a file), the spline's
 * pieces: breaks[n_pieces + 1], d_coefs[n_pieces][WMRSAB_N_PATH][WMRSAB_PP_ORDER] (x', y', x'', y'',
 * x''', y'''), pos_coefs[n_pieces][WMRSAB_N_POSITION][WMRSAB_POS_ORDER] (x, y less the start).
 * n_pieces = 0 for the closed forms (circle, line, figure-eight), whose parameters are in params. */
typedef struct {{
{"".join(f"  wmrsab_real {_c_name(f)};{chr(10)}" for f in gen["start"])}  long n_pieces;
  const wmrsab_real* breaks;
  const wmrsab_real* d_coefs;
  const wmrsab_real* pos_coefs;
}} wmrsab_reference;

{_struct("wmrsab_measurement", tuple(spec["measured"]), "what the controller reads at t_k: the pose of O_p (the axle midpoint) in the world frame of the reference, theta from the x axis counter-clockwise in any branch, and the chassis speeds v (forward, at O_p) and w (counter-clockwise)", MEASURED_NOTES)}
{_struct("wmrsab_output", (*spec["outputs"], *spec["reference"]), "U to hold until t_k+1 (saturated when the scenario says so), the law's demand, the errors, and q_ref(t_k)")}
/* h_d(0) = [0, theta(0)], z1 = 0, Theta_hat = 0, the arc 0, the generator at the start's heading, the
 * clock at 0: as the simulation starts. q0: the robot's pose [x, y, theta] at t = 0. */
void wmrsab_init(wmrsab_state* state, const wmrsab_params* params, const wmrsab_reference* reference,
                 const wmrsab_real q0[3]);

/* What wmrsab_step returns. On any value but WMRSAB_OK the state is left exactly as it was and every
 * field of *out is 0 (U1 = U2 = 0 V: the safe output; hold it, or stop the robot): one bad sample
 * never poisons the next periods. */
typedef enum {{
{statuses}
}} wmrsab_status;

/* One period, k, at t_k = k T_c (k counts the periods since wmrsab_init; it must increase, and a
 * skipped period advances the clock by its T_c): q_ref(t_k) from the reference, the outputs at t_k,
 * and the state advanced to t_k+1. theta may be given in any branch (wrapped to (-pi, pi] as an IMU
 * gives it, or unwrapped): the step unwraps it against the last accepted heading. The step keeps
 * every growing quantity bounded (the clock within the reference's period, the arc and whole turns
 * taken out), so single precision holds for hours. Returns a wmrsab_status. */
int wmrsab_step(wmrsab_state* state, const wmrsab_params* params, const wmrsab_reference* reference,
                unsigned long k, const wmrsab_measurement* m, wmrsab_real T_c, wmrsab_output* out);

/* 0 when every field of *params is inside the parameter table's range (finite; > 0, >= 0 or a 0/1
 * switch where the table says so), else 1 + the index of the first that is not; its name is
 * wmrsab_param_name(index). Check once before the first step. */
int wmrsab_check_params(const wmrsab_params* params);
const char* wmrsab_param_name(int index);

#endif
"""


def _param_conditions(params: tuple[str, ...]) -> list[str]:
    """The C condition on p[i] that the parameter table's range of each field asks (model.json)."""
    from wmrsab._runtime.generated import model_json

    by_symbol = {s: e for e in model_json()["parameters"] for s in e.get("symbols", [])}
    out = []
    for i, name in enumerate(params):
        e = by_symbol[name]
        x = f"p[{i}]"
        if e["type"] == "bool" or e.get("rule") in ("taylor_mask", "path_mode"):
            out.append(f"({x} == 0 || {x} == 1)")
        else:
            bound = {"positive": f"{x} > 0", "nonnegative": f"{x} >= 0", "negative": f"{x} < 0"}.get(e["domain"])
            if bound and e["section"] == "reference":  # a path's parameters are 0 for a circle or a line
                bound = f"({bound} || p[{params.index('path_on')}] == 0)"
            out.append(f"isfinite({x})" + (f" && {bound}" if bound else ""))
    return out


def _source(
    spec: dict,
    sizes: dict[str, int],
    params: tuple[str, ...],
    work: int,
    sz_arg: int,
    sz_res: int,
    real: str,
    core_params: tuple[str, ...],
) -> str:
    def copy(dst: str, src: str, names) -> str:
        return "".join(f"  {dst}[{i}] = {src}->{n};\n" for i, n in enumerate(names))

    def back(dst: str, src: str, names) -> str:
        return "".join(f"  {dst}->{n} = {src}[{i}];\n" for i, n in enumerate(names))

    gen = spec["generator"]
    init = "".join(
        f"  state->{n} = {'q0[2]' if n == 'h_d2' else '0'};\n" for n in spec["state"]
    )  # run_inputs.initial_state: h_d(0) = h(0) = [0, theta(0)], every other state 0
    init += f"  state->{gen['carried']} = reference->{gen['start'][2]};\n"
    init += "  state->theta_unwrapped = q0[2];\n"
    init += "".join(f"  state->{n} = 0;\n" for n in GUARD if n != "theta_unwrapped")
    init += "".join(f"  state->{n} = 0;\n" for n in compensations(spec["state"]))
    init += "".join(f"  state->{n} = 0;\n" for n, _ in COUNTERS)
    meas = tuple(spec["measured"])
    theta = meas.index("theta")
    finite = " && ".join(f"isfinite(m->{n})" for n in meas)
    f = "f" if real == "float" else ""
    hi, lo = TWO_PI[real]
    out_fields = (*spec["outputs"], *spec["reference"])
    zero = "".join(f"  out->{n} = 0;\n" for n in out_fields)
    conditions = _param_conditions(params)
    param_checks = "".join(f"  if (!({c})) return {i + 1};\n" for i, c in enumerate(conditions))
    names = ",\n".join(f'  "{n}"' for n in params)
    meas_copy = "".join(f"  meas[{i}] = {'theta_u' if i == theta else 'm->' + n};\n" for i, n in enumerate(meas))
    headings = ("h_d2", "theta_unwrapped", gen["carried"])
    unturn = "".join(
        f"    wmrsab_add(&state->{n}, &state->{n}_lo, -j * WMRSAB_TWO_PI_HI);\n"
        f"    wmrsab_add(&state->{n}, &state->{n}_lo, -j * WMRSAB_TWO_PI_LO);\n"
        if n in spec["state"]
        else f"    state->{n} = (state->{n} - j * WMRSAB_TWO_PI_HI) - j * WMRSAB_TWO_PI_LO;\n"
        for n in headings
    )
    lows = compensations(spec["state"])
    core_copy = "".join(f"  p[{core_params.index(n)}] = params->{n};\n" for n in params)
    theta_ref = spec["reference"].index("theta_ref")
    checks = "".join(
        f"typedef char wmrsab_{fn}_{arg}_size[({_core_size(fn, arg)} == {ours}) ? 1 : -1];\n"
        for fn, arg, ours in CORE_CHECKS
    )
    return f"""/* wmrsab_controller.c: the interface around CasADi's generated core (wmrsab_core.c). */
#include <math.h>
#include "wmrsab_controller.h"
#include "wmrsab_core.h"

/* the structs are copied field by field: no assumption about their layout; the sizes agree */
typedef char wmrsab_work_fits[(WMRSAB_CORE_SZ_W <= {work}) ? 1 : -1];
{checks}
#define WMRSAB_TWO_PI_HI ((wmrsab_real){hi}) /* 2 pi = HI + LO to twice the precision */
#define WMRSAB_TWO_PI_LO ((wmrsab_real){lo})

/* *hi + *lo += x, compensated (Kahan): *lo keeps what *hi cannot hold, so that a sum of small steps
 * stays exact to the last bit of *hi however long it runs (no -ffast-math: it would undo this) */
static void wmrsab_add(wmrsab_real* hi, wmrsab_real* lo, wmrsab_real x) {{
  wmrsab_real y = x + *lo, s = *hi + y;
  *lo = y - (s - *hi);
  *hi = s;
}}

/* ncomp values at t + t_lo of pieces coefs[n][ncomp][order] after breaks[n + 1] (the driver's rule) */
static void wmrsab_pieces(long n, const wmrsab_real* breaks, const wmrsab_real* coefs, int ncomp, int order,
                          wmrsab_real t, wmrsab_real t_lo, wmrsab_real* out) {{
  long lo = 0, hi = n - 1, mid;
  int j, k;
  wmrsab_real u, v;
  const wmrsab_real* c;
  if (n <= 0) {{
    for (j = 0; j < ncomp; ++j) out[j] = 0;
    return;
  }}
  while (lo < hi) {{ /* the last piece whose start is <= t */
    mid = (lo + hi + 1) / 2;
    if (breaks[mid] <= t) lo = mid; else hi = mid - 1;
  }}
  u = (t - breaks[lo]) + t_lo;
  for (j = 0; j < ncomp; ++j) {{
    c = coefs + (lo * ncomp + j) * order;
    v = c[0];
    for (k = 1; k < order; ++k) v = v * u + c[k];
    out[j] = v;
  }}
}}

static const char* const wmrsab_param_names[WMRSAB_N_PARAMS] = {{
{names}
}};

const char* wmrsab_param_name(int index) {{
  return (index >= 0 && index < WMRSAB_N_PARAMS) ? wmrsab_param_names[index] : "";
}}

int wmrsab_check_params(const wmrsab_params* params) {{
  wmrsab_real p[WMRSAB_N_PARAMS];
{copy("p", "params", params)}{param_checks}  return 0;
}}

/* a refusal: every output 0 (the safe output), the state untouched */
static int wmrsab_refuse(wmrsab_output* out, wmrsab_status status) {{
{zero}  return (int)status;
}}

void wmrsab_init(wmrsab_state* state, const wmrsab_params* params, const wmrsab_reference* reference,
                 const wmrsab_real q0[3]) {{
  (void)params;
{init}}}

int wmrsab_step(wmrsab_state* state, const wmrsab_params* params, const wmrsab_reference* reference,
                unsigned long k, const wmrsab_measurement* m, wmrsab_real T_c, wmrsab_output* out) {{
  wmrsab_real xc[WMRSAB_N_STATE], xl[WMRSAB_N_STATE], dxc[WMRSAB_N_STATE], meas[WMRSAB_N_MEASURED];
  wmrsab_real q_ref[WMRSAB_N_REFERENCE];
  wmrsab_real p[WMRSAB_N_CORE_PARAMS], y[WMRSAB_N_OUTPUTS], d[WMRSAB_N_PATH], pos[WMRSAB_N_POSITION], w[{work}];
  wmrsab_real start[WMRSAB_N_REFERENCE], heading = state->{gen["carried"]}, theta_u, nu, period, period_lo;
  wmrsab_real tau = state->tau, tau_lo = state->tau_lo, arc, j;
  const wmrsab_real* arg[{max(7, sz_arg)}];
  wmrsab_real* res[{max(2, sz_res)}];
  int i;
  if (!(isfinite(T_c) && T_c > 0)) return wmrsab_refuse(out, WMRSAB_BAD_PERIOD);
  if (state->started && k <= state->k_last) return wmrsab_refuse(out, WMRSAB_BAD_TIME);
  if (!({finite})) return wmrsab_refuse(out, WMRSAB_BAD_MEASUREMENT);
  for (i = 0; i < WMRSAB_N_CORE_PARAMS; ++i) p[i] = 0;
{core_copy}{copy("start", "reference", gen["start"])}  /* the clock: t_k less whole periods 2 pi / nu of a closed form (derive's clock_frequency:
   * the step and the generator repeat after one), a compensated sum of the periods since the last */
  wmrsab_add(&tau, &tau_lo, (wmrsab_real)(state->started ? k - state->k_last : k) * T_c);
  arg[0] = p;
  res[0] = &nu;
  if (wmrsab_clock_frequency(arg, res, 0, w, 0)) return wmrsab_refuse(out, WMRSAB_EVAL_FAILED);
  if (reference->n_pieces == 0 && isfinite(nu) && nu > 0) {{
    period = WMRSAB_TWO_PI_HI / nu; /* and its rounding, exact by fma: 2 pi = nu (period + period_lo) */
    period_lo = (fma{f}(-nu, period, WMRSAB_TWO_PI_HI) + WMRSAB_TWO_PI_LO) / nu;
    while (tau >= period) {{
      wmrsab_add(&tau, &tau_lo, -period);
      wmrsab_add(&tau, &tau_lo, -period_lo);
    }}
  }}
  /* theta in any branch: the nearest to the last accepted heading (turns of less than pi per period) */
  theta_u = state->theta_unwrapped + remainder{f}(m->theta - state->theta_unwrapped, WMRSAB_TWO_PI_HI);
  /* the reference generator (reference_posture), its heading in the branch of the last one */
  wmrsab_pieces(reference->n_pieces, reference->breaks, reference->d_coefs, WMRSAB_N_PATH, WMRSAB_PP_ORDER, tau,
                tau_lo, d);
  wmrsab_pieces(reference->n_pieces, reference->breaks, reference->pos_coefs, WMRSAB_N_POSITION, WMRSAB_POS_ORDER,
                tau, tau_lo, pos);
  arg[0] = &tau; arg[1] = start; arg[2] = &heading; arg[3] = p; arg[4] = d; arg[5] = pos;
  res[0] = q_ref;
  if (wmrsab_reference_posture(arg, res, 0, w, 0)) return wmrsab_refuse(out, WMRSAB_EVAL_FAILED);
  q_ref[{theta_ref}] = heading + remainder{f}(q_ref[{theta_ref}] - heading, WMRSAB_TWO_PI_HI);
  /* the controller (controller_increment: controller_step's outputs, and its states' increments) */
{copy("xc", "state", spec["state"])}{copy("xl", "state", lows)}{meas_copy}  arg[0] = &tau; arg[1] = xc; arg[2] = meas; arg[3] = q_ref; arg[4] = p; arg[5] = d; arg[6] = &T_c;
  res[0] = y; res[1] = dxc;
  if (wmrsab_controller_increment(arg, res, 0, w, 0)) return wmrsab_refuse(out, WMRSAB_EVAL_FAILED);
  /* xc_k+1 = xc_k + T_c f by a compensated sum: a slow integrator (Theta_hat adapting by less than an
   * ulp per period late in a run) keeps moving in float */
  for (i = 0; i < WMRSAB_N_STATE; ++i) wmrsab_add(&xc[i], &xl[i], dxc[i]);
  for (i = 0; i < WMRSAB_N_OUTPUTS; ++i) if (!isfinite(y[i])) return wmrsab_refuse(out, WMRSAB_BAD_OUTPUT);
  for (i = 0; i < WMRSAB_N_STATE; ++i) if (!(isfinite(xc[i]) && isfinite(xl[i]))) return wmrsab_refuse(out, WMRSAB_BAD_OUTPUT);
  for (i = 0; i < WMRSAB_N_REFERENCE; ++i) if (!isfinite(q_ref[i])) return wmrsab_refuse(out, WMRSAB_BAD_OUTPUT);
{back("out", "y", spec["outputs"])}{back("out", "q_ref", spec["reference"])}{back("state", "xc", spec["state"])}{back("state", "xl", lows)}  state->{gen["carried"]} = q_ref[{theta_ref}];
  state->theta_unwrapped = theta_u;
  state->tau = tau;
  state->tau_lo = tau_lo;
  state->k_last = k;
  state->started = 1;
  /* bounded for hours (derive/long_run_checks.py: the step reads the arc as h_d1 - h1_odo, and is
   * 2 pi periodic in the headings): the arc taken out of both, whole turns out of every heading */
  arc = state->h1_odo;
  wmrsab_add(&state->h_d1, &state->h_d1_lo, -arc);
  wmrsab_add(&state->h_d1, &state->h_d1_lo, -state->h1_odo_lo);
  wmrsab_add(&state->arc_base, &state->arc_base_lo, arc);
  wmrsab_add(&state->arc_base, &state->arc_base_lo, state->h1_odo_lo);
  state->h1_odo = 0;
  state->h1_odo_lo = 0;
  j = floor{f}(state->theta_unwrapped / WMRSAB_TWO_PI_HI + (wmrsab_real)0.5);
  if (j != 0) {{
{unturn}    state->turns += j;
  }}
  return WMRSAB_OK;
}}
"""


def _table(name: str, values: np.ndarray) -> str:
    flat = np.asarray(values, float).ravel()
    body = ",\n".join("  " + ", ".join(repr(float(v)) for v in flat[i : i + 4]) for i in range(0, len(flat), 4))
    return f"static const wmrsab_real {name}[{len(flat)}] = {{\n{body}\n}};\n"


def _reference_h(sc: Any, spec: dict, ref: Any) -> str:
    start = "".join(f"  {v!r},  /* {n} */\n" for n, v in zip(spec["generator"]["start"], map(float, ref.q0)))
    if ref.n_pieces:
        tables = _table("WMRSAB_PATH_BREAKS", ref.breaks) + _table("WMRSAB_PATH_D", ref.coefs)
        tables += _table("WMRSAB_PATH_POS", ref.pos_coefs)
        pieces = f"  {ref.n_pieces}L, WMRSAB_PATH_BREAKS, WMRSAB_PATH_D, WMRSAB_PATH_POS\n"
    else:
        tables, pieces = "", "  0L, 0, 0, 0  /* a closed form: its parameters are in WMRSAB_PARAMS */\n"
    return f"""/* reference.h: the trajectory of the exported scenario ({sc.reference.shape}), in the field order of
 * wmrsab_reference. Include it once: static const wmrsab_reference WMRSAB_REFERENCE. */
#ifndef WMRSAB_REFERENCE_H
#define WMRSAB_REFERENCE_H
#include "wmrsab_controller.h"
{tables}static const wmrsab_reference WMRSAB_REFERENCE = {{
{start}{pieces}}};
#endif
"""


def _sensors_h(sc: Any, precision: str) -> str:
    """The sampled loop's sensor model (wmrsab/_runtime/sensors.h, the simulation's own) in the
    export's precision, and the scenario's settings for it."""
    from wmrsab._runtime.compile import SENSORS

    f = "f" if precision == "single" else ""
    c = sc.controller
    cfg = [float(c.counts), 1.0 if c.pose == "odometry" else 0.0, sc.robot.r_w, sc.robot.b]
    return f"""/* wmrsab_sensors.h: optional. The sensor model the simulation validated the controller with (the
 * same source as the simulation's driver: wmrsab/_runtime/sensors.h), in the export's precision:
 * wmrsab_sensor_measure(WMRSAB_SENSOR_CONFIG, &memory, k, T_c, pose, counts, NULL, NULL, m) gives
 * the measurement m = [x, y, theta, v, w] (a wmrsab_measurement's fields, in this order) from both
 * encoders' counts and a pose (or dead reckoning, the config's second value). */
#ifndef WMRSAB_EXPORT_SENSORS_H
#define WMRSAB_EXPORT_SENSORS_H
#include "wmrsab_controller.h"
#define WMRSAB_SENSOR_REAL wmrsab_real
#define WMRSAB_SENSOR_COS cos{f}
#define WMRSAB_SENSOR_SIN sin{f}
/* the scenario's: counts per wheel revolution (at the wheel, through the gear; 0: none), pose from
 * odometry (1) or a pose sensor (0), r_w [m], b [m] */
static const wmrsab_real WMRSAB_SENSOR_CONFIG[4] = {{{", ".join(repr(v) + f for v in cfg)}}};
{SENSORS.read_text().split("#define WMRSAB_SENSORS_H", 1)[1].rsplit("#endif", 1)[0].strip()}
#endif
"""


def _params_h(sc: Any, params: tuple[str, ...], values: np.ndarray) -> str:
    lines = "".join(f"  {v!r},  /* {n} */\n" for n, v in zip(params, values.tolist()))
    return f"""/* params.h: the parameters and gains of the exported scenario ({sc.simulation.variant} plant), in the
 * field order of wmrsab_params. Include it once: static const wmrsab_params WMRSAB_PARAMS. */
#ifndef WMRSAB_PARAMS_H
#define WMRSAB_PARAMS_H
#include "wmrsab_controller.h"
static const wmrsab_params WMRSAB_PARAMS = {{
{lines}}};
#endif
"""


HARNESS = r"""/* harness.c: steps the exported controller through replay.csv (a simulated run, every update) and
 * checks U and q_ref against the simulation. Usage: ./harness replay.csv [tolerance]; exit 0 when
 * every value agrees within the tolerance (default 1e-12 relative to 1 + |value|). Prints the largest
 * error, then the time of one step over 20 replays of every step (this machine's clock). Row k is
 * step k = t / T_c. */
#define _POSIX_C_SOURCE 199309L /* clock_gettime */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "params.h"
#include "reference.h"
#include "wmrsab_controller.h"

#define N_CHECKED (WMRSAB_N_REFERENCE + 4) /* q_ref, U1, U2, U1_raw, U2_raw */
#define ANGLE_CHECKED @ANGLE@ /* theta_ref: compared modulo 2 pi */
#define N_COLS (1 + WMRSAB_N_MEASURED + N_CHECKED)
#define MAX_ROWS 200000
#define PASSES 20

static wmrsab_measurement rows[MAX_ROWS];
static unsigned long steps[MAX_ROWS];

static int by_value(const void* a, const void* b) {
  double x = *(const double*)a, y = *(const double*)b;
  return (x > y) - (x < y);
}

static void start(wmrsab_state* st, const wmrsab_measurement* first) {
  wmrsab_real q0[3];
  q0[0] = first->x; q0[1] = first->y; q0[2] = first->theta;
  wmrsab_init(st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, q0);
}

/* the time of one step, replaying the rows PASSES times from the start: the median over the steps
 * of each step's fastest pass (its own cost, not the machine's noise) and the slowest of any pass
 * (the worst this machine gave: caches, interrupts) */
static void time_steps(long n, wmrsab_real T_c) {
  static double ns[MAX_ROWS];
  wmrsab_state st;
  wmrsab_output out;
  struct timespec a, b;
  double worst = 0.0, slowest_fastest = 0.0;
  long k;
  int pass;
  for (k = 0; k < n; ++k) ns[k] = 1e300;
  for (pass = 0; pass < PASSES; ++pass) {
    start(&st, &rows[0]);
    for (k = 0; k < n; ++k) {
      double d;
      clock_gettime(CLOCK_MONOTONIC, &a);
      wmrsab_step(&st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, steps[k], &rows[k], T_c, &out);
      clock_gettime(CLOCK_MONOTONIC, &b);
      d = (double)(b.tv_sec - a.tv_sec) * 1e9 + (double)(b.tv_nsec - a.tv_nsec);
      if (d < ns[k]) ns[k] = d;
      if (d > worst) worst = d;
    }
  }
  for (k = 0; k < n; ++k) if (ns[k] > slowest_fastest) slowest_fastest = ns[k];
  qsort(ns, (size_t)n, sizeof ns[0], by_value);
  printf("step time: median %.0f ns, slowest step %.0f ns (each step's fastest of %d replays); worst %.0f ns (any "
         "replay)\n", ns[n / 2], slowest_fastest, PASSES, worst);
}

int main(int argc, char** argv) {
  FILE* f;
  char line[8192];
  double v[N_COLS], got[N_CHECKED], T_c = 0.0, tol = argc > 2 ? atof(argv[2]) : 1e-12, worst = 0.0, e;
  wmrsab_state st;
  wmrsab_measurement m;
  wmrsab_output out;
  long k = 0;
  unsigned long step;
  int i, n, status;
  if (argc < 2 || !(f = fopen(argv[1], "r"))) { fprintf(stderr, "usage: harness replay.csv [tol]\n"); return 2; }
  if (!fgets(line, sizeof line, f) || sscanf(line, "# T_c = %lf", &T_c) != 1) { fprintf(stderr, "no T_c line\n"); return 2; }
  if (!fgets(line, sizeof line, f)) return 2; /* the header */
  while (fgets(line, sizeof line, f)) {
    char* s = line;
    for (n = 0; n < N_COLS; ++n) v[n] = strtod(s, &s), s += (*s == ',');
@FIELDS@
    step = (unsigned long)(v[0] / T_c + 0.5); /* t_k = k T_c */
    if (k < MAX_ROWS) { rows[k] = m; steps[k] = step; }
    if (k == 0) start(&st, &m);
    if ((status = wmrsab_step(&st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, step, &m, (wmrsab_real)T_c, &out))) {
      fprintf(stderr, "step %ld refused: wmrsab_status %d\n", k, status);
      return 1;
    }
@CHECKED@
    for (i = 0; i < N_CHECKED; ++i) {
      e = got[i] - v[1 + WMRSAB_N_MEASURED + i];
      if (i == ANGLE_CHECKED) e = remainder(e, 6.283185307179586); /* the step keeps headings within (-pi, pi] */
      e = fabs(e) / (1.0 + fabs(v[1 + WMRSAB_N_MEASURED + i]));
      if (e > worst) worst = e;
    }
    ++k;
  }
  fclose(f);
  if (k == 0) { fprintf(stderr, "replay.csv holds no step\n"); return 1; }
  printf("%ld steps, largest error of U and q_ref relative to 1 + |value|: %.3e (tolerance %.1e)\n", k, worst, tol);
  if (k > 0) time_steps(k < MAX_ROWS ? k : MAX_ROWS, (wmrsab_real)T_c);
  return worst <= tol ? 0 : 1;
}
"""

MAKEFILE = """# make: the harness; make check: replay the simulated run; make sanitize: the same with ASan/UBSan
CC ?= gcc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2
SRC = wmrsab_controller.c wmrsab_core.c
# the replay's tolerance (relative to 1 + |value|) for this precision: @TOL_WHY@
TOL ?= @TOL@

harness: harness.c $(SRC) wmrsab_controller.h wmrsab_core.h params.h reference.h
\t$(CC) $(CFLAGS) -o $@ harness.c $(SRC) -lm

check: harness
\t./harness replay.csv $(TOL)

sanitize: harness.c $(SRC)
\t$(CC) $(CFLAGS) -g -fsanitize=address,undefined -fno-sanitize-recover=all -o harness-san harness.c $(SRC) -lm
\t./harness-san replay.csv $(TOL)

controller.o: $(SRC)
\t$(CC) $(CFLAGS) -c -o wmrsab_core.o wmrsab_core.c
\t$(CC) $(CFLAGS) -c -o controller.o wmrsab_controller.c

# the controller for a Cortex-M4F (Debian's gcc-arm-none-eabi): code size and stack use
ARM_CC ?= arm-none-eabi-gcc
ARM_FLAGS = -std=c99 -Wall -Wextra -Werror -pedantic -O2 -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -mthumb
m4: $(SRC)
\t$(ARM_CC) $(ARM_FLAGS) -fstack-usage -fcallgraph-info=su -c -o wmrsab_core.m4.o wmrsab_core.c
\t$(ARM_CC) $(ARM_FLAGS) -fstack-usage -fcallgraph-info=su -c -o wmrsab_controller.m4.o wmrsab_controller.c
\tarm-none-eabi-size wmrsab_core.m4.o wmrsab_controller.m4.o
\tcat wmrsab_core.m4.su wmrsab_controller.m4.su
\tarm-none-eabi-nm -u wmrsab_core.m4.o wmrsab_controller.m4.o

.PHONY: check sanitize m4
"""


def _readme(sc: Any, spec: dict, precision: str, period: float, ref: Any) -> str:
    gen = spec["generator"]
    size = 4 if precision == "single" else 8
    tables = (
        f"the trajectory's {ref.n_pieces:,} spline pieces take {size * (ref.breaks.size + ref.coefs.size + ref.pos_coefs.size):,} "
        "bytes of read-only tables"
        if ref.n_pieces
        else "the trajectory is a closed form: no tables"
    )
    return f"""# The wmrsab controller, exported

The discrete controller derived in `derive/sampled.py` (the Kanayama law (22), the SAB law (63)
and the adaptation (65), their integrators and the odometry arc by forward Euler) and its
reference generator (`derive/reference.py`: q_ref(t) in closed form for a circle, a line and the
figure-eight, from the spline's pieces for waypoints and files), exported by `wmrsab export` in
**{precision}** precision for the {sc.simulation.variant} plant's scenario ({sc.reference.shape}).

- `wmrsab_controller.h` / `.c`: the interface (`wmrsab_init`, `wmrsab_step`, named structs);
- `wmrsab_core.h` / `.c`: CasADi's generated code of `controller_step` and `reference_posture`
  (only `<math.h>`);
- `params.h`: the scenario's parameters and gains (`WMRSAB_PARAMS`);
- `reference.h`: its trajectory (`WMRSAB_REFERENCE`: the start and, for a path given as data, the
  spline's pieces as read-only tables; here {tables});
- `replay.csv`: {REPLAY_T:g} s of a simulated run at T_c = {period:g} s, every update: t, the
  measurement, and the simulated q_ref, U1, U2, U1_raw, U2_raw (exact states and no delay: the
  scenario's sensors and latency are the robot's, the step is the same);
- `harness.c`: steps the controller through the replay and checks U and q_ref (`make check`).

State: {", ".join(spec["state"])} (the controller's; h_d1 and h1_odo less arc_base, h_d2 less
`turns` whole turns), {gen["carried"]} (the generator's last heading), {", ".join(GUARD)} (the last
accepted heading, and what keeps float exact for hours), a compensation `<state>_lo` of each
controller state (its integrators add by a compensated sum), then {", ".join(n for n, _ in COUNTERS)}.
Measured: {", ".join(spec["measured"])}. Outputs: {", ".join(spec["outputs"])}, {", ".join(spec["reference"])}.

    wmrsab_state st;
    wmrsab_output out;
    if (wmrsab_check_params(&WMRSAB_PARAMS)) {{ /* 1 + the index of a field out of range */ }}
    wmrsab_init(&st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, q0);      /* q0: the robot's pose at t = 0 */
    /* period k = 0, 1, 2, ... (t_k = k T_c): read the sensors into a wmrsab_measurement m, then */
    if (wmrsab_step(&st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, k, &m, T_c, &out) != WMRSAB_OK) {{
      /* refused: the state is unchanged and out is all 0 (U1 = U2 = 0 V) */
    }}
    /* apply out.U1, out.U2 until t_k + T_c */

A firmware main loop (the step every T_c from a timer interrupt or an RTOS task; `read_*` and
`set_pwm` are the board's):

    #include "wmrsab_controller.h"
    #include "params.h"      /* WMRSAB_PARAMS */
    #include "reference.h"   /* WMRSAB_REFERENCE */
    #define T_C {period!r}f   /* s: the period the controller was exported and verified at */
    static wmrsab_state st;

    int control_start(void) {{
      wmrsab_real q0[3];
      if (wmrsab_check_params(&WMRSAB_PARAMS)) return -1;   /* a field out of its range */
      read_pose(&q0[0], &q0[1], &q0[2]);                    /* x, y [m], theta [rad] of O_p */
      wmrsab_init(&st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, q0);
      return 0;
    }}

    void control_tick(unsigned long k) {{                    /* k = 0, 1, 2, ...: t_k = k T_c */
      wmrsab_measurement m;
      wmrsab_output out;
      read_pose(&m.x, &m.y, &m.theta);  /* the world frame of the reference; theta in any branch */
      read_chassis_speeds(&m.v, &m.w);  /* v [m/s], w [rad/s]: from the encoders (wmrsab_sensors.h) */
      if (wmrsab_step(&st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, k, &m, T_C, &out) != WMRSAB_OK) {{
        /* refused: out is all 0 (0 V); count the refusals and stop the robot after a few */
      }}
      set_pwm(LEFT, out.U1 / supply_voltage());   /* motor 1: the left wheel, (v - b w) / r_w */
      set_pwm(RIGHT, out.U2 / supply_voltage());  /* motor 2: the right wheel */
    }}

`wmrsab_step` returns a `wmrsab_status`:
{chr(10).join(f"- `{name}` ({k}): {why}" for k, (name, why) in enumerate(STATUSES))}

On any refusal the state is left exactly as it was and every output is 0: one bad sample (a NaN
from a sensor, a repeated period) does not poison the next periods. The step is told its period's
number k, not a time: a float t_k would stop telling periods apart after 4.7 h at 1 kHz (its ulp
reaches 1 ms). It keeps its own clock within the reference's period 2 pi / nu (a compensated sum,
the period exact by fma), takes the arc out of h_d1 and h1_odo and whole turns out of every heading
after each step (`derive/long_run_checks.py` proves the law unchanged by both), so no value it
holds grows with the run: single precision holds for hours. The odometry's whole arc is
`arc_base + arc_base_lo + h1_odo`; the headings it holds are within (-pi, pi], `turns` turns less
than the robot's. theta may be given in any
branch (wrapped to (-pi, pi], as an IMU gives it, or unwrapped): the step takes the branch nearest
its last accepted heading, so the robot may turn by less than pi per period. The generator unwraps
the heading atan2(y', x') next to its last value the same way (|w_ref| T_c < pi).

    make check        # gcc -std=c99 -Wall -Wextra -Werror -pedantic -O2, then the replay
    make sanitize     # the same under AddressSanitizer and UndefinedBehaviorSanitizer
"""


def _core(out: Path, functions: list[Any], precision: str) -> int:
    """CasADi's C of the exported functions (prefixed wmrsab_) in wmrsab_core.c/.h; returns the
    work array size both need."""
    import casadi as ca

    gen = ca.CodeGenerator(
        "wmrsab_core.c",
        {"with_header": True, "casadi_real": PRECISIONS[precision], "casadi_int": "long int", "prefix": "wmrsab_"},
    )
    for f in functions:
        gen.add(ca.Function(f"wmrsab_{f.name()}", f.sx_in(), f.call(f.sx_in()), f.name_in(), f.name_out()))
    gen.generate(str(out) + "/")
    work = max(f.sz_w() for f in functions)
    core = _used_parameters((out / "wmrsab_core.c").read_text())
    (out / "wmrsab_core.c").write_text(_float_maths(core) if precision == "single" else core)
    head = (out / "wmrsab_core.h").read_text() + f"\n#define WMRSAB_CORE_SZ_W {work}\n"
    # the sizes of the core's own arguments, which wmrsab_controller.c checks against model.json's
    for f in functions:
        for i in range(f.n_in()):
            head += f"#define {_core_size(f.name(), f.name_in(i))} {f.size1_in(i)}\n"
        for i in range(f.n_out()):
            head += f"#define {_core_size(f.name(), f.name_out(i))} {f.size1_out(i)}\n"
    (out / "wmrsab_core.h").write_text(head)
    return work


_LITERAL = re.compile(r"(?<![\w.])(\d+\.\d*(?:[eE][-+]?\d+)?|\d+[eE][-+]?\d+)(?![\w.])")
_LIBM = re.compile(
    r"\b(sin|cos|tan|asin|acos|atan|atan2|sinh|cosh|tanh|exp|log|pow|sqrt|fabs|fmax|fmin|floor|ceil|erf)\("
)
FLOAT_MIN, FLOAT_MAX = 1.1754943508222875e-38, 3.4028234663852886e38


def _float_literal(m: re.Match) -> str:
    """A float literal, unless float cannot hold it (e.g. a 1e-300 guard: it was 0 in float before too)."""
    v = abs(float(m.group(1)))
    return m.group(1) + ("f" if v == 0 or FLOAT_MIN <= v <= FLOAT_MAX else "")


def _float_maths(core: str) -> str:
    """The single-precision core in float arithmetic only: the libm calls renamed to their float
    forms (sinf, cosf, powf, ...; <tgmath.h> would do it, but newlib's lacks the complex long double
    names) and every floating literal a float: a double one promotes the whole expression to double,
    which a Cortex-M4F runs in software."""
    return _LITERAL.sub(_float_literal, _LIBM.sub(lambda m: m.group(1) + "f(", core))


def _core_size(function: str, argument: str) -> str:
    return f"WMRSAB_CORE_{function.upper()}_{argument.upper()}"


# the interface's sizes (model.json) against the core's (CasADi's functions): a compile error if they differ
CORE_CHECKS = (
    ("controller_increment", "xc", "WMRSAB_N_STATE"), ("controller_increment", "m", "WMRSAB_N_MEASURED"),
    ("controller_increment", "q_ref", "WMRSAB_N_REFERENCE"), ("controller_increment", "p", "WMRSAB_N_CORE_PARAMS"),
    ("controller_increment", "d", "WMRSAB_N_PATH"), ("controller_increment", "y", "WMRSAB_N_OUTPUTS"),
    ("controller_increment", "dxc", "WMRSAB_N_STATE"),
    ("reference_posture", "q_ref", "WMRSAB_N_REFERENCE"), ("reference_posture", "p", "WMRSAB_N_CORE_PARAMS"),
    ("reference_posture", "d", "WMRSAB_N_PATH"), ("reference_posture", "p_pos", "WMRSAB_N_POSITION"),
    ("clock_frequency", "p", "WMRSAB_N_CORE_PARAMS"),
)  # fmt: skip


def export(sc: Any, out: Path, precision: str = "double") -> dict[str, Any]:
    """Write the export folder; returns what export.json records."""
    import casadi as ca

    from wmrsab._runtime.generated import load_model, model_json
    from wmrsab.parameters import parameter_vector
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
    work = _core(out, funcs, precision)
    sz_arg, sz_res = max(f.sz_arg() for f in funcs), max(f.sz_res() for f in funcs)
    from wmrsab.reference import build

    ref = build(sc)
    (out / "wmrsab_controller.h").write_text(_header(spec, sizes, params, PRECISIONS[precision]))
    source = _source(spec, sizes, params, work, sz_arg, sz_res, PRECISIONS[precision], core_params)
    (out / "wmrsab_controller.c").write_text(source)
    values = dict(zip(core_params, parameter_vector(sc, model)))
    (out / "params.h").write_text(_params_h(sc, params, np.array([values[n] for n in params])))
    table_bytes = (4 if precision == "single" else 8) * (ref.breaks.size + ref.coefs.size + ref.pos_coefs.size)
    if table_bytes > LARGE_TABLE_BYTES:  # a long logged file: say so before the write takes minutes
        warnings.warn(
            f"export: the trajectory's {ref.n_pieces:,} spline pieces take {table_bytes / 1e6:.3g} MB of read-only "
            "tables in reference.h (a firmware target may not hold them; a shorter or resampled path is smaller)",
            RuntimeWarning,
            stacklevel=2,
        )
    (out / "reference.h").write_text(_reference_h(sc, spec, ref))
    (out / "wmrsab_sensors.h").write_text(_sensors_h(sc, precision))
    from wmrsab.pil import write_firmware

    n_reals = 2 * len(spec["state"]) + 1 + len(GUARD)  # wmrsab_state's real fields, before its counters
    write_firmware(out, spec, n_reals)
    fields = "\n".join(f"    m.{n} = (wmrsab_real)v[{1 + i}];" for i, n in enumerate(spec["measured"]))
    checked = [f"out.{n}" for n in (*spec["reference"], "U1", "U2", "U1_raw", "U2_raw")]
    got = "\n".join(f"    got[{i}] = (double){c};" for i, c in enumerate(checked))
    harness = HARNESS.replace("@FIELDS@", fields).replace("@CHECKED@", got)
    harness = harness.replace("@ANGLE@", str(spec["reference"].index("theta_ref")))
    (out / "harness.c").write_text(harness)
    _makefile(out, DOUBLE_REPLAY_TOLERANCE, "the simulation's own arithmetic (double)")
    (out / "README.md").write_text(_readme(sc, spec, precision, period, ref))
    run = simulate_sampled(replay_sc, "compiled", ref)  # the exported tables, which cover the replay's 2 s
    _write_replay(out / "replay.csv", run, spec, period)
    info = {
        "precision": precision, "period": period, "variant": sc.simulation.variant, "shape": sc.reference.shape,
        "path_pieces": ref.n_pieces, "replay_status": run.status, "params": list(params),
    }  # fmt: skip
    (out / MARKER).write_text(json.dumps(info, indent=1) + "\n")  # an export from here on (the loop run below)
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


def measure(out: Path) -> dict[str, Any]:
    """Build and replay (make check), and the Cortex-M4F build (make m4): what they print, or why not."""
    import shutil
    import subprocess

    lines: list[str] = []
    result: dict[str, Any] = {"lines": lines}
    if not (shutil.which("make") and shutil.which("gcc")):
        lines.append("- not measured: no make or gcc on the exporting machine")
        return result
    check = subprocess.run(["make", "-C", str(out), "check", "TOL=1"], capture_output=True, text=True, timeout=600)
    for line in check.stdout.splitlines():
        if "1 + |value|: " in line:
            result["replay_error"] = float(line.split("1 + |value|: ")[1].split()[0])
        if "step" in line:  # the replay's error (whatever the precision) and the step's time
            lines.append(f"- host{'' if check.returncode == 0 else ' (failed)'}: {line.split(' (tolerance')[0]}")
    if shutil.which("arm-none-eabi-gcc"):
        m4 = subprocess.run(["make", "-C", str(out), "m4"], capture_output=True, text=True, timeout=600)
        printed = m4.stdout.splitlines()
        size = [line for line in printed if line.strip().startswith(("text", *"0123456789"))]
        lines.append("- Cortex-M4F (arm-none-eabi-gcc -O2 -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard), bytes:")
        lines += [f"      {line}" for line in size]
        total, chain, outside = stack_chain(out)
        if total:
            result["stack_bytes"] = total
            lines.append(
                f"- stack, the deepest chain from wmrsab_step (-fcallgraph-info): {total:,} bytes "
                f"({' + '.join(f'{name} {n:,}' for name, n in chain)}), and what the library calls below take"
            )
        called = sorted({ln.split()[-1] for ln in printed if ln.strip().startswith("U ")} - set(CORE_NAMES))
        if called:
            result["calls_outside"] = called
            lines.append(f"- calls outside the export (arm-none-eabi-nm -u): {', '.join(called)}")
        if outside:
            lines.append(f"- library functions below wmrsab_step, their own stack not counted: {', '.join(outside)}")
        result["m4"] = m4.returncode == 0
    else:
        lines.append("- Cortex-M4F: not built (no arm-none-eabi-gcc; Debian: apt-get install gcc-arm-none-eabi)")
    return result


CORE_NAMES = ("wmrsab_controller_increment", "wmrsab_reference_posture", "wmrsab_clock_frequency")


def stack_chain(out: Path, root: str = "wmrsab_step") -> tuple[int, list[tuple[str, int]], list[str]]:
    """The deepest stack from root over the call graphs gcc wrote (-fcallgraph-info=su, *.ci): its
    total bytes, the chain (function, its own frame), and the functions below root whose frames gcc
    does not know (libm, libc: not counted). (0, [], []) without the graphs."""
    node = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
    edge = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
    frame: dict[str, int | None] = {}
    calls: dict[str, set[str]] = {}
    for ci in sorted(out.glob("*.m4.ci")):
        text = ci.read_text()
        for title, label in node.findall(text):
            m = re.search(r"(\d+) bytes", label)
            if m or title not in frame:
                frame[title] = int(m.group(1)) if m else None
        for a, b in edge.findall(text):
            calls.setdefault(a, set()).add(b)
    if root not in frame:
        return 0, [], []
    best: dict[str, tuple[int, list[tuple[str, int]]]] = {}
    unknown: set[str] = set()

    def deepest(f: str, seen: frozenset) -> tuple[int, list[tuple[str, int]]]:
        if f in best:
            return best[f]
        own = frame.get(f)
        if own is None:
            unknown.add(f.rsplit(":", 1)[-1])
            own = 0
        below = [deepest(g, seen | {f}) for g in calls.get(f, ()) if g not in seen]
        depth, chain = max(below, default=(0, []))
        best[f] = (own + depth, [(f.rsplit(":", 1)[-1], own), *chain])
        return best[f]

    total, chain = deepest(root, frozenset())
    return total, [c for c in chain if c[1]], sorted(unknown)


SINGLE_TOLERANCE = 0.01  # an index that moves by more than this with the float controller is said


def single_in_the_loop(sc: Any, out: Path, period: float) -> dict[str, Any]:
    """The single-precision build in the MuJoCo loop against the built-in double step, over the
    scenario's horizon: how far each index moves; a warning line above 1 %."""
    import warnings

    from wmrsab.scenario import with_changes

    try:
        from wmrsab.mujoco.sim import MujocoUnavailable, run
    except ImportError:  # pragma: no cover - the module imports mujoco lazily
        return {"line": "- single precision in the loop: not measured (no MuJoCo)"}
    run_sc = with_changes(sc, {"controller": {"period": period}})
    try:
        double, single = run(run_sc), run(run_sc, controller=out)
    except MujocoUnavailable:
        return {"line": '- single precision in the loop: not measured (pip install "wmrsab[mujoco]")'}
    if double.status != "ok" or single.status != "ok":
        line = (
            f"- single precision in the loop (MuJoCo): built-in double {double.status}, exported single {single.status}"
        )
        warnings.warn(f"export: {line[2:]}", RuntimeWarning, stacklevel=3)
        return {"line": line, "moved": None}
    moved = {k: abs(single.indices[k] / double.indices[k] - 1) for k in ("e1", "e2", "e3", "e4")}
    line = f"- single precision in the loop (MuJoCo, T = {sc.simulation.T:g} s): the indices move by " + ", ".join(
        f"{k} {100 * v:.2g} %" for k, v in moved.items()
    )
    worst = max(moved, key=lambda k: moved[k])
    if moved[worst] > SINGLE_TOLERANCE:
        warnings.warn(
            f"export: in single precision {worst} moves by {100 * moved[worst]:.3g} % (more than "
            f"{100 * SINGLE_TOLERANCE:g} %) against the double-precision controller on the MuJoCo plant",
            RuntimeWarning,
            stacklevel=3,
        )
    return {"line": line, "moved": moved}


def _used_parameters(c_source: str) -> str:
    """CasADi's generated functions leave some parameters unused (iw, mem, ...): each definition gets
    `(void)name;` for every parameter, so that -Wall -Wextra -Werror builds it unchanged otherwise."""
    import re

    def touch(m: re.Match) -> str:
        names = [p.strip().split()[-1].lstrip("*") for p in m.group(2).split(",") if p.strip() not in ("", "void")]
        return m.group(0) + "".join(f" (void){n};" for n in names)

    return re.sub(
        r"^((?:static |CASADI_SYMBOL_EXPORT )?[\w ]+\**\s*\w+)\(([^()]*)\) \{$", touch, c_source, flags=re.MULTILINE
    )


def _write_replay(path: Path, r: Any, spec: dict, period: float) -> None:
    cols = [*spec["measured"], *spec["reference"], "U1", "U2", "U1_raw", "U2_raw"]
    table = np.column_stack([r.t, *(r[c] for c in cols)])
    if not np.all(np.isfinite(table)):
        raise WmrsabError("export: the replay run diverged; export a scenario that converges")
    with path.open("w") as fh:
        fh.write(f"# T_c = {period!r}\n{','.join(['t', *cols])}\n")
        np.savetxt(fh, table, delimiter=",", fmt="%.17g")
