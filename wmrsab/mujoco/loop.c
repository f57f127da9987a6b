/* The MuJoCo plant's closed loop, control period by control period, in C: wmrsab/mujoco/sim.py's
 * Python loop (run_python) operation for operation, which stays its reference (tests/test_mujoco.py
 * compares every series, index and peak exactly). The controller, the reference generator and the
 * sensor model are the compiled library's own functions (driver.c), passed in as pointers. */
#include <math.h>
#include "hold.h"

typedef int (*wmrsab_step_fn)(double, const double *, const double *, const double *, const double *,
                              const double *, double, double *, double *);
typedef int (*wmrsab_reference_fn)(double, const double *, double *, const double *, long, const double *,
                                   const double *, const double *, double *, double *);
typedef int (*wmrsab_measure_fn)(const double *, void *, long, double, const double *, const double *,
                                 const double *, const double *, double *);

typedef struct {
  wmrsab_step_fn step;
  wmrsab_reference_fn reference;
  wmrsab_measure_fn measure; /* NULL: the controller measures the exact states */
  const double *p, *start, *breaks, *coefs, *pos;
  long n_pieces;
  double *heading, *path_d, *q_ref; /* the generator's memory and outputs */
  double *y, *xc, *xc_next;         /* the controller's outputs and states */
  const double *sensor_cfg;
  void *sensor_memory;
  const double *noise; /* NULL, or one row of noise_stride per update */
  long noise_stride;
  int U_at[2], raw_at[2], ep_at[3], e_at[2], edot_at[2], arc, n_xc, qpos_wheel[2];
  double T_c, U_max, blowup, r_w, w, a2[2], b2[2], open_U[2];
  long n_ctrl, every;
  int delay, open_loop;
} wmrsab_loop_cfg;

typedef struct {
  long k, n_rows;
  int hold_pending; /* paused after update k's record, before its hold */
  double theta, theta_prev, J[4], prev_rates[4];
  int have_prev;
  double demand[3]; /* peak |U_raw|, peak |U|, time the demand spent above U_max */
  double slip_window, held[2], U[2], peak_raw;
  int why; /* 0, or why the loop diverged: 1 MuJoCo's unstable acceleration, 2 the demand or the pose */
} wmrsab_loop_state;

enum { PAUSED, FINISHED, DIVERGED, FAILED };
#define N_COLUMNS 27 /* sim.py SERIES */

static double py_mod(double a, double b) { /* Python's float %: the sign of b */
  double r = fmod(a, b);
  if (r != 0) {
    if ((b < 0) != (r < 0)) r += b;
  } else {
    r = copysign(0.0, b);
  }
  return r;
}

static double nan_max(double a, double b) { return (isnan(a) || isnan(b)) ? NAN : fmax(a, b); } /* np.maximum */

static double peak(double a, double b) { return (isnan(a) || isnan(b)) ? NAN : fmax(fabs(a), fabs(b)); }

static double forward_speed(const mjData *d, double theta) {
  return d->qvel[0] * cos(theta) + d->qvel[1] * sin(theta);
}

/* Update k: measure, the controller, the indices' integrands, the peaks, the divergence check and
 * the sample row. Returns non-zero when a generated function failed. */
static int update(const mjData *d, const wmrsab_hold_cfg *hc, wmrsab_hold_state *hs, const wmrsab_loop_cfg *c,
                  wmrsab_loop_state *s, double *rows, long max_rows) {
  const double *qp = d->qpos, *qv = d->qvel;
  long k = s->k;
  double t = k * c->T_c;
  double yaw = atan2(2 * (qp[3] * qp[6] + qp[4] * qp[5]), 1 - 2 * (qp[5] * qp[5] + qp[6] * qp[6]));
  s->theta += py_mod(yaw - s->theta_prev + M_PI, 2 * M_PI) - M_PI;
  s->theta_prev = yaw;
  double x = qp[0], y = qp[1], v = forward_speed(d, s->theta), w = qv[5];
  double m[5] = {x, y, s->theta, v, w};
  if (c->measure) {
    double pose[3] = {x, y, s->theta};
    double phi[2] = {qp[c->qpos_wheel[0]], qp[c->qpos_wheel[1]]}, omega[2] = {qv[hc->dof[0]], qv[hc->dof[1]]};
    const double *noise = c->noise ? c->noise + k * c->noise_stride : 0;
    c->measure(c->sensor_cfg, c->sensor_memory, k, c->T_c, pose, phi, omega, noise, m);
  }
  if (c->reference(t, c->start, c->heading, c->p, c->n_pieces, c->breaks, c->coefs, c->pos, c->path_d, c->q_ref))
    return 1;
  if (c->step(t, c->xc, m, c->q_ref, c->p, c->path_d, c->T_c, c->y, c->xc_next)) return 1;
  const double *Y = c->y;
  double U[2] = {Y[c->U_at[0]], Y[c->U_at[1]]}, raw[2] = {Y[c->raw_at[0]], Y[c->raw_at[1]]};
  if (c->open_loop) {
    U[0] = raw[0] = c->open_U[0];
    U[1] = raw[1] = c->open_U[1];
  }
  double ep[3] = {Y[c->ep_at[0]], Y[c->ep_at[1]], Y[c->ep_at[2]]}, e[2] = {Y[c->e_at[0]], Y[c->e_at[1]]};
  double ed[2] = {Y[c->edot_at[0]], Y[c->edot_at[1]]};
  double rates[4] = {ep[0] * ep[0] + ep[1] * ep[1], ep[2] * ep[2], e[0] * e[0] + e[1] * e[1], ed[0] * ed[0] + ed[1] * ed[1]};
  for (int i = 0; i < 4; i++) {
    if (s->have_prev) s->J[i] += 0.5 * c->T_c * (rates[i] + s->prev_rates[i]);
    s->prev_rates[i] = rates[i];
  }
  s->have_prev = 1;
  s->peak_raw = peak(raw[0], raw[1]);
  s->demand[0] = nan_max(s->demand[0], s->peak_raw);
  s->demand[1] = nan_max(s->demand[1], peak(U[0], U[1]));
  if (k < c->n_ctrl && s->peak_raw > c->U_max) s->demand[2] += c->T_c;
  if (d->warning[mjWARN_BADQACC].number > 0) {
    s->why = 1;
  } else if (!(isfinite(raw[0]) && isfinite(raw[1]) && s->peak_raw < c->blowup && fabs(x) < 1e3 && fabs(y) < 1e3)) {
    s->why = 2;
  }
  if ((k % c->every == 0 || (s->why && !s->n_rows)) && s->n_rows < max_rows) {
    double row[N_COLUMNS] = {t, x, y, s->theta, c->q_ref[0], c->q_ref[1], c->q_ref[2], ep[0], ep[1], ep[2],
                             e[0], e[1], ed[0], ed[1], U[0], U[1], raw[0], raw[1], hs->i_arm[0], hs->i_arm[1],
                             v, w, c->xc[c->arc], s->slip_window, hs->contacts[0], hs->contacts[2], hs->mu_window};
    for (int j = 0; j < N_COLUMNS; j++) rows[s->n_rows * N_COLUMNS + j] = row[j];
    s->n_rows++;
    s->slip_window = 0.0;
    hs->mu_window = 0.0;
  }
  s->U[0] = U[0];
  s->U[1] = U[1];
  return 0;
}

/* Update k's voltages (or, delayed, the previous update's) held over the period, the controller's
 * states advanced, and the wheel slip at its end. */
static void hold(const mjModel *m, mjData *d, const wmrsab_hold_cfg *hc, wmrsab_hold_state *hs,
                 const wmrsab_loop_cfg *c, wmrsab_loop_state *s) {
  double t = s->k * c->T_c, U[2] = {s->U[0], s->U[1]};
  if (c->delay) { /* U_k waits one period: U_{k-1} (0 before the first) is applied */
    U[0] = s->held[0];
    U[1] = s->held[1];
    s->held[0] = s->U[0];
    s->held[1] = s->U[1];
  }
  double tau_v[2] = {c->a2[0] + c->b2[0] * sin(c->w * t), c->a2[1] + c->b2[1] * sin(c->w * t)};
  wmrsab_mujoco_hold(m, d, hc, hs, U, tau_v, t);
  for (int i = 0; i < c->n_xc; i++) c->xc[i] = c->xc_next[i];
  double v_new = forward_speed(d, s->theta), wheels = c->r_w * 0.5 * (d->qvel[hc->dof[0]] + d->qvel[hc->dof[1]]);
  double slip = fabs(v_new) > 0.05 ? fabs(wheels - v_new) / fabs(v_new) : 0.0;
  if (slip > s->slip_window) s->slip_window = slip;
}

/* Updates from s->k on until update `pause` is recorded (PAUSED: its hold is pending; a frame is
 * drawn there), the last update n_ctrl (FINISHED), a divergence (DIVERGED) or a failed generated
 * function (FAILED). rows: max_rows x N_COLUMNS, filled from s->n_rows. */
int wmrsab_mujoco_periods(const mjModel *m, mjData *d, const wmrsab_hold_cfg *hc, wmrsab_hold_state *hs,
                          const wmrsab_loop_cfg *c, wmrsab_loop_state *s, double *rows, long max_rows, long pause) {
  for (;;) {
    if (s->hold_pending) {
      hold(m, d, hc, hs, c, s);
      s->hold_pending = 0;
      s->k++;
    }
    if (update(d, hc, hs, c, s, rows, max_rows)) return FAILED;
    if (s->why) return DIVERGED;
    if (s->k == pause) {
      s->hold_pending = s->k < c->n_ctrl;
      return s->k < c->n_ctrl ? PAUSED : FINISHED;
    }
    if (s->k == c->n_ctrl) return FINISHED;
    s->hold_pending = 1;
  }
}
