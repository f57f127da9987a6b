"""The C of an export (`wmrsab export`): CasADi's core of the exported functions, the interface
around it (named structs, the status, the guard that keeps every value bounded), the parameters,
the trajectory and the sensor model, every size and name from generated/model.json."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab._runtime.inputs import POS_ORDER, PP_ORDER
from wmrsab.errors import WmrsabError
from wmrsab.exported import COUNTERS, GUARD, PRECISIONS, STATUSES, compensations, state_reals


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


def header(spec: dict, sizes: dict[str, int], params: tuple[str, ...], real: str) -> str:
    gen = spec["generator"]
    state = state_reals(spec)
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


def source(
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


def reference_h(sc: Any, spec: dict, ref: Any) -> str:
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


def sensors_h(sc: Any, precision: str) -> str:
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


def params_h(sc: Any, params: tuple[str, ...], values: np.ndarray) -> str:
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


def core(out: Path, functions: list[Any], precision: str) -> int:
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
