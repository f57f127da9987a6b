/* Runs the whole horizon of a closed loop in compiled code: fixed-step integration with the
 * generated one-step map, outputs decimated every `sub` steps, stop at the first non-finite or
 * blown-up state. Linked with the CasADi-generated wmrsab_model.c. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "wmrsab_model.h"
#if defined(__SSE__)
#include <xmmintrin.h>
#define FTZ_ON() unsigned int csr_saved_ = _mm_getcsr(); _mm_setcsr(csr_saved_ | 0x8040)
#define FTZ_OFF() _mm_setcsr(csr_saved_)
#else
#define FTZ_ON() do {} while (0)
#define FTZ_OFF() do {} while (0)
#endif

typedef int (*eval_t)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);
typedef int (*work_t)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);
/* wmrsab_sil_step of a `wmrsab export` folder (software in the loop, any precision): it steps the
 * export's own wmrsab_state (ctx, which the caller owns) at t_k, with its own parameters and reference
 * (params.h), and writes, in double and in the order of model.json's names, state: the controller's
 * state, then the generator's last heading; out: the outputs, then q_ref(t_k). */
typedef int (*exported_step_t)(void* ctx, double* state, double t_k, const double* m, double T_c, double* out);

#define BLOWUP 1e9
#define CHATTER_HZ 5.0 /* the sampled loop's chattering: the RMS of U above this frequency */
#include "wmrsab_layout.h" /* the sizes model.json declares: written by derive/ */
#include "sensors.h"       /* the sensor model, shared with an export (wmrsab_sensors.h) */
#define ND WMRSAB_ND /* the reference data input d: the first three derivatives of x(t), y(t) of a path */
#ifndef WMRSAB_PP_ORDER
#error "WMRSAB_PP_ORDER: compile with -DWMRSAB_PP_ORDER (wmrsab/_runtime/inputs.py PP_ORDER)"
#endif
#define PP_ORDER WMRSAB_PP_ORDER /* coefficients per polynomial piece of each d component */
#define POS_ORDER (PP_ORDER + 1) /* and of the position, one degree higher */
/* the sensor model writes x, y, theta, v, w (sensor_measure) */
typedef char wmrsab_measures_five[(WMRSAB_N_MEASURED == 5 && WMRSAB_N_REFERENCE == 3) ? 1 : -1];

/* ncomp values at t of a piecewise polynomial: n pieces, breaks[n + 1], coefs[n][ncomp][order]
 * (highest power first, in t - breaks[i]); zeros when n == 0 (closed-form references need no data). */
static void pp_values(long n, const double* breaks, const double* coefs, int ncomp, int order, double t,
                      double* d) {
  long lo = 0, hi = n - 1, mid;
  int j, k;
  double u, v;
  const double* c;
  if (n <= 0) {
    for (j = 0; j < ncomp; ++j) d[j] = 0.0;
    return;
  }
  while (lo < hi) { /* the last piece whose start is <= t */
    mid = (lo + hi + 1) / 2;
    if (breaks[mid] <= t) lo = mid; else hi = mid - 1;
  }
  u = t - breaks[lo];
  for (j = 0; j < ncomp; ++j) {
    c = coefs + (lo * ncomp + j) * order;
    v = c[0];
    for (k = 1; k < order; ++k) v = v * u + c[k];
    d[j] = v;
  }
}

/* d(t): a path's derivatives (ND components of PP_ORDER coefficients) */
static void pp_eval(long n, const double* breaks, const double* coefs, double t, double* d) {
  pp_values(n, breaks, coefs, ND, PP_ORDER, t, d);
}

/* The work memory one generated function declares, and three state vectors of nx values. */
struct Work {
  casadi_int* iw;
  casadi_real* w;
  const casadi_real** arg;
  casadi_real** res;
  double *x, *xn, *er;
};

static void work_close(struct Work* m) {
  free(m->iw); free(m->w); free(m->arg); free(m->res); free(m->x); free(m->xn); free(m->er);
}

/* Non-zero when out of memory (then nothing is left allocated): say so, never write through NULL. */
static int work_open(struct Work* m, work_t wk, int nx) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  wk(&sz_arg, &sz_res, &sz_iw, &sz_w);
  m->iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  m->w = malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  m->arg = malloc(sizeof(casadi_real*) * (sz_arg > 7 ? sz_arg : 7));
  m->res = malloc(sizeof(casadi_real*) * (sz_res > 2 ? sz_res : 2));
  m->x = malloc(sizeof(double) * (nx > 0 ? nx : 1));
  m->xn = malloc(sizeof(double) * (nx > 0 ? nx : 1));
  m->er = malloc(sizeof(double) * (nx > 0 ? nx : 1));
  if (m->iw && m->w && m->arg && m->res && m->x && m->xn && m->er) return 0;
  work_close(m);
  return 1;
}

/* What a run watches at every accepted step (monitor_<loop>, derive/closed_loop.py MONITOR_NAMES):
 * peaks[2 j] = max |m_j|, peaks[2 j + 1] += h over the steps that end with m_j > 0 (a limit
 * exceeded, for the *_over entries). The peaks of a run are these, never the output samples'.
 * peaks == NULL: nothing is watched. The caller's peaks accumulate over chunked calls. */
struct Monitor {
  eval_t f;
  struct Work w;
  int n;
  double* peaks;
};

static int monitor_open(struct Monitor* mo, eval_t f, work_t wk, const casadi_int* sp, double* peaks) {
  mo->f = f;
  mo->n = (int)sp[0];
  mo->peaks = peaks;
  if (!peaks) return 0;
  return work_open(&mo->w, wk, mo->n);
}

static void monitor_close(struct Monitor* mo) {
  if (mo->peaks) work_close(&mo->w);
}

/* m at (t, x) after a step of length h (h = 0: the first state, peaks only). Non-zero if the
 * evaluation failed. */
static int monitor_at(struct Monitor* mo, double t, const double* x, const double* p, const double* d, double h) {
  int j;
  double a, *m = mo->w.x;
  if (!mo->peaks) return 0;
  mo->w.arg[0] = &t; mo->w.arg[1] = x; mo->w.arg[2] = p; mo->w.arg[3] = d;
  mo->w.res[0] = m;
  if (mo->f(mo->w.arg, mo->w.res, mo->w.iw, mo->w.w, 0)) return 1;
  for (j = 0; j < mo->n; ++j) {
    a = fabs(m[j]);
    if (a > mo->peaks[2 * j] || isnan(a)) mo->peaks[2 * j] = a;
    if (m[j] > 0.0) mo->peaks[2 * j + 1] += h;
  }
  return 0;
}

/* Returns the number of samples written after the initial one (n_out when the run completed);
 * *bad_step receives the index of the failing step, or -1. */
static long run(eval_t f, work_t wk, struct Monitor* mo, int nx, const double* x0, const double* p,
                const double* c, long n_pp, const double* breaks, const double* coefs,
                double t0, double h, long n_out, long sub, double* out, long* bad_step) {
  double dd[3 * ND];
  const double hold = 0.0; /* the sign of (63) at every stage: the loop as derived */
  struct Work m;
  double t;
  long k, j, done = 0;
  int i, ok = 1;
  *bad_step = -1;
  if (work_open(&m, wk, nx)) return -1;
  pp_eval(n_pp, breaks, coefs, t0, dd);
  if (monitor_at(mo, t0, x0, p, dd, 0.0)) { work_close(&m); *bad_step = 0; return 0; }
  double *x = m.x, *xn = m.xn;
  const casadi_real** arg = m.arg;
  casadi_real** res = m.res;
  memcpy(x, x0, sizeof(double) * nx);
  memcpy(out, x0, sizeof(double) * nx);
  *bad_step = -1;
  FTZ_ON();
  for (k = 1; k <= n_out && ok; ++k) {
    for (j = 0; j < sub; ++j) {
      long n = (k - 1) * sub + j;
      t = t0 + (double)n * h; /* no accumulated round-off in t */
      pp_eval(n_pp, breaks, coefs, t, dd);
      pp_eval(n_pp, breaks, coefs, t + 0.5 * h, dd + ND);
      pp_eval(n_pp, breaks, coefs, t + h, dd + 2 * ND);
      arg[0] = &t; arg[1] = x; arg[2] = &h; arg[3] = p; arg[4] = c; arg[5] = dd; arg[6] = &hold;
      res[0] = xn; res[1] = NULL; /* the error estimate is not needed at a fixed step */
      if (f(arg, res, m.iw, m.w, 0)) { ok = 0; *bad_step = n; break; }
      for (i = 0; i < nx; ++i) {
        if (!isfinite(xn[i]) || fabs(xn[i]) > BLOWUP) { ok = 0; break; }
      }
      if (!ok || monitor_at(mo, t + h, xn, p, dd + 2 * ND, h)) { ok = 0; *bad_step = n; break; }
      memcpy(x, xn, sizeof(double) * nx);
    }
    if (!ok) break;
    memcpy(out + k * nx, x, sizeof(double) * nx);
    done = k;
  }
  FTZ_OFF();
  work_close(&m);
  return done;
}

/* Error-controlled steps h_max / 2^k, k = 0..levels, on a dyadic grid: positions count in units
 * of the smallest step, a step of level k starts only at a multiple of its own length, so every
 * sample time (a multiple of h_max) is reached exactly and t carries no accumulated round-off.
 * A step is accepted when max_i |err_i| / ((atol + rtol max(|x_i|, |x_next_i|)) scale_i) <= 1. The estimate
 * is of second order (error ~ h^3): the step doubles when the norm is below 1/16 (twice below what
 * doubling would bring back to 1/2), and a rejection halves it as often as the norm asks.
 * c holds levels + 1 coefficient rows of ncoef values. *level carries the current level between
 * calls. info[0..2] accumulate accepted steps, rejected steps and the smallest step taken. A step
 * at the smallest size is accepted even above tolerance (a step floor: the sign law's switching
 * would otherwise collapse the step) and counted in info[4]. On a non-finite or blown-up state
 * info[3] is the time. Returns the samples written (n_out if done). */
/* Advance x from smallest-step position *pos to end (positions in units of h_min from t0) by
 * error-controlled steps; *lv carries the level. Returns 0, or 1 on a failed evaluation or a
 * non-finite or blown-up state (info[3] = its time). */
static int adaptive_segment(eval_t f, struct Work* m, struct Monitor* mo, int nx, const double* p, const double* c, long ncoef,
                            int levels, long n_pp, const double* breaks, const double* coefs, double t0,
                            double h_min, long long* pos, long long end, double rtol, double atol,
                            const double* tol_scale, int* level, double* info) {
  double dd[3 * ND];
  const double hold = 1.0; /* the sign of (63) held over each step (see derive/integrator.py) */
  double *x = m->x, *xn = m->xn, *er = m->er;
  const casadi_real** arg = m->arg;
  casadi_real** res = m->res;
  long long len;
  int i, lv = *level, ok = 1;
  double t, h, en, a, scale;
  while (*pos < end) {
    len = 1LL << (levels - lv);
    while (*pos % len != 0) { /* not aligned for this level: a smaller step (end is aligned for all) */
      ++lv;
      len >>= 1;
    }
    h = h_min * (double)len;
    t = t0 + h_min * (double)*pos;
    pp_eval(n_pp, breaks, coefs, t, dd);
    pp_eval(n_pp, breaks, coefs, t + 0.5 * h, dd + ND);
    pp_eval(n_pp, breaks, coefs, t + h, dd + 2 * ND);
    arg[0] = &t; arg[1] = x; arg[2] = &h; arg[3] = p; arg[4] = c + ncoef * lv; arg[5] = dd; arg[6] = &hold;
    res[0] = xn; res[1] = er;
    if (f(arg, res, m->iw, m->w, 0)) { ok = 0; info[3] = t; break; }
    en = 0.0;
    for (i = 0; i < nx; ++i) {
      a = fabs(x[i]);
      scale = fabs(xn[i]);
      scale = (atol + rtol * (a > scale ? a : scale)) * tol_scale[i]; /* not fmax: a libm call */
      a = fabs(er[i]);
      if (!(a <= en * scale)) { /* a new largest ratio (divide only then), or NaN */
        if (isnan(a) || isnan(scale)) { en = INFINITY; break; } /* a non-finite estimate is a rejection */
        en = a / scale;
      }
    }
    if (en > 1.0 && lv >= levels) { /* the step floor: accepted and counted (a discontinuity) */
      info[4] += 1.0;
      en = 1.0;
    }
    if (en <= 1.0) {
      for (i = 0; i < nx; ++i) {
        if (!isfinite(xn[i]) || fabs(xn[i]) > BLOWUP) { ok = 0; break; }
      }
      if (!ok || monitor_at(mo, t + h, xn, p, dd + 2 * ND, h)) { ok = 0; info[3] = t; break; }
      memcpy(x, xn, sizeof(double) * nx);
      *pos += len;
      info[0] += 1.0;
      if (h < info[2]) info[2] = h;
      if (en < 0.0625 && lv > 0) --lv; /* alignment is checked before the next step */
    } else {
      info[1] += 1.0;
      ++lv;
      if (en > 64.0 && lv < levels) ++lv; /* far off: the error falls 8x per halving */
    }
  }
  *level = lv;
  return ok ? 0 : 1;
}

static long run_adaptive(eval_t f, work_t wk, struct Monitor* mo, int nx, const double* x0, const double* p, const double* c,
                         long ncoef, int levels, long n_pp, const double* breaks, const double* coefs,
                         double t0, double h_max, long n_out, long sub, double rtol, double atol,
                         const double* tol_scale, double* out, int* level, double* info) {
  struct Work m;
  const long long unit = 1LL << levels;     /* smallest steps per h_max */
  const long long per_sample = unit * sub;  /* smallest steps per output sample */
  const double h_min = h_max / (double)unit;
  long long pos = 0;
  long k, done = 0;
  int lv = *level;
  if (work_open(&m, wk, nx)) return -1;
  if (lv < 0) lv = 0;
  if (lv > levels) lv = levels;
  memcpy(m.x, x0, sizeof(double) * nx);
  memcpy(out, x0, sizeof(double) * nx);
  FTZ_ON();
  {
    double d0[ND];
    pp_eval(n_pp, breaks, coefs, t0, d0);
    if (monitor_at(mo, t0, x0, p, d0, 0.0)) { info[3] = t0; n_out = 0; }
  }
  for (k = 1; k <= n_out; ++k) {
    if (adaptive_segment(f, &m, mo, nx, p, c, ncoef, levels, n_pp, breaks, coefs, t0, h_min, &pos, per_sample * k,
                         rtol, atol, tol_scale, &lv, info))
      break;
    memcpy(out + k * nx, m.x, sizeof(double) * nx);
    done = k;
  }
  FTZ_OFF();
  *level = lv;
  work_close(&m);
  return done;
}

/* What the controller measures at update k (the order of model.json's controller "measured":
 * x, y, theta, v, w): sensors.h's model (the one an export ships), fed the counts the encoders
 * give for the true wheel angles phi (1 = left, 2 = right). cfg: counts per wheel revolution (0:
 * the true wheel speeds omega), pose source (0: the true pose, 1: odometry from q(0)), r_w, b. */
static void sensor_measure(const double* cfg, wmrsab_sensor_memory* st, long k, double T_c, const double* pose,
                           const double* phi, const double* omega, const double* noise, double* m) {
  long counts[2] = {0, 0};
  int i;
  if (cfg[0] > 0)
    for (i = 0; i < 2; ++i) counts[i] = (long)floor(phi[i] * cfg[0] / 6.283185307179586);
  wmrsab_sensor_measure(cfg, st, k, T_c, pose, counts, omega, noise, m);
}

/* The chattering of a sampled U: u_k through two first-order high-pass filters in series, each
 * y_k = a (y_{k-1} + x_k - x_{k-1}) with a = tau / (tau + T_c), tau = 1 / (2 pi CHATTER_HZ) (backward
 * Euler of s tau / (1 + s tau)); from rest at k = 0 (y_0 = 0), so a constant U has none. */
struct Chatter {
  double hp1, hp2, u_prev;
};

static double chatter_step(struct Chatter* c, long k, double T_c, double u) {
  const double tau = 1.0 / (2.0 * 3.141592653589793 * CHATTER_HZ), a = tau / (tau + T_c);
  const double hp1_prev = c->hp1;
  c->hp1 = k == 0 ? 0.0 : a * (c->hp1 + u - c->u_prev);
  c->hp2 = k == 0 ? 0.0 : a * (c->hp2 + c->hp1 - hp1_prev);
  c->u_prev = u;
  return c->hp2;
}

/* the RMS above CHATTER_HZ of u_0 .. u_{n-1} over k >= (n - 1) / 2, as the sampled loop reports it */
double wmrsab_chatter_rms(const double* u, long n, double T_c) {
  struct Chatter c = {0.0, 0.0, 0.0};
  double ms = 0.0;
  long k, m = 0;
  for (k = 0; k < n; ++k) {
    const double above = chatter_step(&c, k, T_c, u[k]);
    if (2 * k >= n - 1) { ms += above * above; ++m; }
  }
  return m ? sqrt(ms / (double)m) : NAN;
}

size_t wmrsab_sensor_memory_size(void) { return sizeof(wmrsab_sensor_memory); }

int wmrsab_measure(const double* cfg, void* st, long k, double T_c, const double* pose, const double* phi,
                   const double* omega, const double* noise, double* m) {
  sensor_measure(cfg, (wmrsab_sensor_memory*)st, k, T_c, pose, phi, omega, noise, m);
  return 0;
}

/* q_ref(t) as the controller computes it (reference_posture, derive/reference.py): the path's
 * derivatives d and position (zeros for closed-form shapes) from its pieces, the start q_ref(0), and
 * *heading, the generator's last heading (it unwraps atan2), which it advances. d is written too. */
struct Path {
  long n;
  const double *breaks, *coefs, *pos, *start;
};

static int reference_at(struct Work* g, const struct Path* path, const double* p, double t, double* heading,
                        double* d, double* q_ref) {
  double pos[WMRSAB_N_POSITION];
  int flag;
  pp_eval(path->n, path->breaks, path->coefs, t, d);
  pp_values(path->n, path->breaks, path->pos, WMRSAB_N_POSITION, POS_ORDER, t, pos);
  g->arg[0] = &t; g->arg[1] = path->start; g->arg[2] = heading; g->arg[3] = p; g->arg[4] = d; g->arg[5] = pos;
  g->res[0] = q_ref;
  flag = reference_posture(g->arg, g->res, g->iw, g->w, 0);
  if (!flag) *heading = q_ref[2];
  return flag;
}

/* row r of the sampled loop's output: the plant state x, the controller's xc and its outputs y (NULL: NaN) */
static void put_row(long r, int nx, int nxc, int ny, const double* x, const double* xc, const double* y,
                    double* out_x, double* out_xc, double* out_y) {
  int i;
  memcpy(out_x + r * nx, x, sizeof(double) * nx);
  memcpy(out_xc + r * nxc, xc, sizeof(double) * nxc);
  for (i = 0; i < ny; ++i) out_y[r * ny + i] = y ? y[i] : NAN;
}

/* The sampled loop: at t_k = k T_c the discrete controller (controller_step, derive/sampled.py)
 * reads the measured states of x (indices io[0..4]) and the reference robot (io[5..7]), returns y_k
 * and its next state; U_k (y[io[8..9]], or U_{k-1} with delay = 1, 0 before the first) is held over
 * [t_k, t_{k+1}), which the loop f (the plant with U as its last two parameters) crosses by
 * error-controlled steps landing on t_{k+1}. The indices (77)-(80) are the trapezoidal integrals of
 * the controller's e_p (y[io[12..14]]), e (io[15..16]) and e' (io[17..18]) over the updates, in
 * info[5..8]; info[0..4] as run_adaptive; info[10..11] the RMS of U1, U2 above CHATTER_HZ over
 * [T/2, T] (two first-order high-pass filters); info[12..13] the peaks of |U1_raw|, |U2_raw| over the
 * updates, info[14] the time their larger one spent above info[15] (U_max, set by the caller); mo
 * watches the plant between updates. Rows every `every` updates: x, xc and y. sensor (NULL:
 * the exact states) is the cfg of sensor_measure, noise its (n_ctrl + 1) x 5 additions (or NULL);
 * exported (NULL: the built-in step) an exported controller's wmrsab_step.
 * Returns the rows written after the first, or -1 when out of memory. */
static long run_sampled(eval_t f, work_t wk, struct Monitor* mo, int nx, const double* x0, double* p, int np_ctrl, const double* c,
                        long ncoef, int levels, long n_pp, const double* breaks, const double* coefs,
                        const double* pos_coefs, const double* start, double T_c,
                        long n_ctrl, long every, long sub, double rtol, double atol, const double* tol_scale,
                        const int* io, int nxc, const double* xc0, int ny, int delay, const double* sensor,
                        const double* noise, exported_step_t exported, void* exported_ctx, double* out_x, double* out_xc,
                        double* out_y, int* level, double* info) {
  struct Work m, w, g;
  const struct Path path = {n_pp, breaks, coefs, pos_coefs, start};
  const long long unit = 1LL << levels;
  const long long per_period = unit * sub;
  const double h_min = T_c / (double)sub / (double)unit;
  long long pos = 0;
  long k, rows = -1;
  int i, lv = *level, bad = 0;
  double t, d[ND], meas[WMRSAB_N_MEASURED], qref[WMRSAB_N_REFERENCE], rate[4], prev[4], held[2] = {0.0, 0.0};
  wmrsab_sensor_memory sensor_state = {{0, 0}, 0.0, 0.0, 0.0};
  double heading = start[2];
  struct Chatter chatter[2] = {{0.0, 0.0, 0.0}, {0.0, 0.0, 0.0}}; /* U1, U2: mean square above CHATTER_HZ, [T/2, T] */
  double ms[2] = {0.0, 0.0};
  long n_ms = 0;
  double *xc, *xcn, *y;
  if (work_open(&m, wk, nx)) return -1;
  /* xcn and y hold an export's state and outputs too: the heading after xc, q_ref after y */
  if (work_open(&w, controller_step_work, nxc + ny + WMRSAB_N_REFERENCE + 1)) { work_close(&m); return -1; }
  if (work_open(&g, reference_posture_work, 0)) { work_close(&w); work_close(&m); return -1; }
  xc = w.x; xcn = w.xn; y = w.er;
  if (lv < 0) lv = 0;
  if (lv > levels) lv = levels;
  memcpy(m.x, x0, sizeof(double) * nx);
  memcpy(xc, xc0, sizeof(double) * nxc);
  FTZ_ON();
  for (k = 0; k <= n_ctrl; ++k) {
    t = h_min * (double)pos; /* the plant's own clock: no accumulated round-off */
    if (sensor) { /* io[0..2] x, y, theta; io[3], io[4] v, w; io[19] h1 */
      double pose[3], phi[2], omega[2];
      const double b = sensor[3], r_w = sensor[2];
      for (i = 0; i < 3; ++i) pose[i] = m.x[io[i]];
      phi[0] = (m.x[io[19]] - b * m.x[io[2]]) / r_w; /* rolling without slip: h1 and theta give the wheels */
      phi[1] = (m.x[io[19]] + b * m.x[io[2]]) / r_w;
      omega[0] = (m.x[io[3]] - b * m.x[io[4]]) / r_w;
      omega[1] = (m.x[io[3]] + b * m.x[io[4]]) / r_w;
      sensor_measure(sensor, &sensor_state, k, T_c, pose, phi, omega, noise ? noise + 5 * k : NULL, meas);
    } else {
      for (i = 0; i < WMRSAB_N_MEASURED; ++i) meas[i] = m.x[io[i]];
    }
    if (exported) { /* the exported C: its own reference and parameters; it advances its state in place */
      memcpy(xcn, xc, sizeof(double) * nxc);
      xcn[nxc] = heading;
      if (exported(exported_ctx, xcn, t, meas, T_c, y)) { info[3] = t; break; }
      heading = xcn[nxc];
      memcpy(qref, y + ny, sizeof qref);
    } else {
      if (reference_at(&g, &path, p, t, &heading, d, qref)) { info[3] = t; break; }
      w.arg[0] = &t; w.arg[1] = xc; w.arg[2] = meas; w.arg[3] = qref; w.arg[4] = p; w.arg[5] = d; w.arg[6] = &T_c;
      w.res[0] = y; w.res[1] = xcn;
      if (controller_step(w.arg, w.res, w.iw, w.w, 0)) { info[3] = t; break; }
    }
    /* the held loop's reference robot shows what the controller tracked: the generator's q_ref */
    for (i = 0; i < WMRSAB_N_REFERENCE; ++i) m.x[io[5 + i]] = qref[i];
    for (i = 0; i < ny; ++i) if (!isfinite(y[i]) || fabs(y[i]) > BLOWUP) bad = 1;
    for (i = 0; i < nxc; ++i) if (!isfinite(xcn[i]) || fabs(xcn[i]) > BLOWUP) bad = 1;
    if (bad && k > 0) { info[3] = t; break; } /* the rows and peaks stop at the last good update */
    for (i = 0; i < 2; ++i) { /* non-finite counts as infinite: a first update that diverged */
      double a = isfinite(y[io[10 + i]]) ? fabs(y[io[10 + i]]) : INFINITY;
      if (a > info[12 + i]) info[12 + i] = a;
    }
    if (bad) { /* at the first update: its row is the start, with the outputs that diverged */
      put_row(++rows, nx, nxc, ny, m.x, xc, y, out_x, out_xc, out_y);
      info[3] = t;
      break;
    }
    if (k < n_ctrl && (fabs(y[io[10]]) > info[15] || fabs(y[io[11]]) > info[15])) info[14] += T_c;
    rate[0] = y[io[12]] * y[io[12]] + y[io[13]] * y[io[13]];
    rate[1] = y[io[14]] * y[io[14]];
    rate[2] = y[io[15]] * y[io[15]] + y[io[16]] * y[io[16]];
    rate[3] = y[io[17]] * y[io[17]] + y[io[18]] * y[io[18]];
    if (k > 0)
      for (i = 0; i < 4; ++i) info[5 + i] += 0.5 * T_c * (rate[i] + prev[i]);
    memcpy(prev, rate, sizeof rate);
    for (i = 0; i < 2; ++i) {
      const double above = chatter_step(&chatter[i], k, T_c, y[io[8 + i]]);
      if (2 * k >= n_ctrl) ms[i] += above * above;
    }
    if (2 * k >= n_ctrl) ++n_ms;
    if (k % every == 0) put_row(++rows, nx, nxc, ny, m.x, xc, y, out_x, out_xc, out_y);
    if (k == n_ctrl) break;
    if (delay) {
      p[np_ctrl] = held[0]; p[np_ctrl + 1] = held[1];
      held[0] = y[io[8]]; held[1] = y[io[9]];
    } else {
      p[np_ctrl] = y[io[8]]; p[np_ctrl + 1] = y[io[9]];
    }
    pp_eval(n_pp, breaks, coefs, t, d);
    if (monitor_at(mo, t, m.x, p, d, 0.0)) { info[3] = t; break; } /* the new U from t_k on */
    if (adaptive_segment(f, &m, mo, nx, p, c, ncoef, levels, n_pp, breaks, coefs, 0.0, h_min, &pos, per_period * (k + 1),
                         rtol, atol, tol_scale, &lv, info))
      break;
    memcpy(xc, xcn, sizeof(double) * nxc);
  }
  FTZ_OFF();
  if (rows < 0 && k == 0) /* failed before its first outputs: the start is its one sample, outputs NaN */
    put_row(++rows, nx, nxc, ny, x0, xc0, NULL, out_x, out_xc, out_y);
  info[9] = (double)k; /* updates done (n_ctrl when the run completed) */
  info[10] = n_ms ? sqrt(ms[0] / (double)n_ms) : NAN; /* RMS of U1, U2 above CHATTER_HZ, second half */
  info[11] = n_ms ? sqrt(ms[1] / (double)n_ms) : NAN;
  *level = lv;
  work_close(&g);
  work_close(&w);
  work_close(&m);
  return rows;
}

/* y_k = outputs(t_k, x_k, p, d(t_k)) for k < n. */
static int eval_outputs(eval_t f, work_t wk, int nx, int ny, long n, const double* ts,
                        const double* xs, const double* p, long n_pp, const double* breaks,
                        const double* coefs, double* ys) {
  double d[ND];
  struct Work m;
  long k;
  int flag = 0;
  if (work_open(&m, wk, 0)) return 2; /* out of memory */
  FTZ_ON();
  for (k = 0; k < n && !flag; ++k) {
    pp_eval(n_pp, breaks, coefs, ts[k], d);
    m.arg[0] = ts + k; m.arg[1] = xs + k * nx; m.arg[2] = p; m.arg[3] = d;
    m.res[0] = ys + k * ny;
    flag = f(m.arg, m.res, m.iw, m.w, 0);
  }
  FTZ_OFF();
  work_close(&m);
  return flag;
}

/* The step's linear part L(p, d0) (stiff_<loop>, see derive/integrator.py) as a dense column-major
 * matrix of the n x n its sparsity declares. Returns n; -1 when n x n exceeds cap or memory ran out.
 * In C: through the CasADi virtual machine it took about 5x longer (87 against 18 us), once per run. */
static long linear_part(eval_t f, work_t wk, const casadi_int* sp, const double* p, const double* d0,
                        double* L, long cap) {
  const casadi_int nrow = sp[0], ncol = sp[1], *colind = sp + 2, *row = sp + 3 + ncol;
  struct Work m;
  double* nz;
  casadi_int c, k;
  int flag;
  if (nrow * ncol > cap) return -1;
  if (work_open(&m, wk, (int)(colind[ncol] > 0 ? colind[ncol] : 1))) return -1;
  nz = m.x; /* colind[ncol] values: the nonzeros */
  m.arg[0] = p; m.arg[1] = d0; m.res[0] = nz;
  flag = f(m.arg, m.res, m.iw, m.w, 0);
  memset(L, 0, sizeof(double) * (size_t)(nrow * ncol));
  for (c = 0; c < ncol && !flag; ++c)
    for (k = colind[c]; k < colind[c + 1]; ++k) L[row[k] + c * nrow] = nz[k];
  work_close(&m);
  return flag ? -1 : (long)nrow;
}

/* Every run of a loop watches monitor_<loop> at every accepted step when peaks is not NULL (see
 * struct Monitor): 2 values per entry of model.json "monitors". */
#define MONITOR_OPEN(name, mo, peaks)                                                                 \
  if (monitor_open(&mo, monitor_##name, monitor_##name##_work, monitor_##name##_sparsity_out(0), peaks)) \
    return -1

#define VARIANT(name)                                                                      \
  long wmrsab_run_##name(int nx, const double* x0, const double* p, const double* c,     \
                         long n_pp, const double* breaks, const double* coefs,           \
                         double t0, double h, long n_out, long sub, double* out,         \
                         long* bad_step, double* peaks) {                                \
    struct Monitor mo;                                                                   \
    long r;                                                                              \
    MONITOR_OPEN(name, mo, peaks);                                                       \
    r = run(step_##name, step_##name##_work, &mo, nx, x0, p, c, n_pp, breaks, coefs, t0, h, \
            n_out, sub, out, bad_step);                                                  \
    monitor_close(&mo);                                                                  \
    return r;                                                                            \
  }                                                                                      \
  long wmrsab_run_adaptive_##name(int nx, const double* x0, const double* p, const double* c, \
                                  long ncoef, int levels, long n_pp, const double* breaks, \
                                  const double* coefs, double t0, double h_max, long n_out, \
                                  long sub, double rtol, double atol,                      \
                                  const double* tol_scale, double* out, int* level,        \
                                  double* info, double* peaks) {                           \
    struct Monitor mo;                                                                   \
    long r;                                                                              \
    MONITOR_OPEN(name, mo, peaks);                                                       \
    r = run_adaptive(step_##name, step_##name##_work, &mo, nx, x0, p, c, ncoef, levels, n_pp, \
                     breaks, coefs, t0, h_max, n_out, sub, rtol, atol, tol_scale, out,    \
                     level, info);                                                       \
    monitor_close(&mo);                                                                  \
    return r;                                                                            \
  }                                                                                      \
  long wmrsab_run_sampled_##name(int nx, const double* x0, double* p, int np_ctrl, const double* c, \
                                 long ncoef, int levels, long n_pp, const double* breaks,  \
                                 const double* coefs, const double* pos_coefs,             \
                                 const double* start, double T_c, long n_ctrl, long every, \
                                 long sub, double rtol, double atol, const double* tol_scale, \
                                 const int* io, int nxc, const double* xc0, int ny, int delay, \
                                 const double* sensor, const double* noise, exported_step_t exported, \
                                 void* exported_ctx,                                       \
                                 double* out_x, double* out_xc, double* out_y, int* level,  \
                                 double* info, double* peaks) {                            \
    struct Monitor mo;                                                                   \
    long r;                                                                              \
    MONITOR_OPEN(name, mo, peaks);                                                       \
    r = run_sampled(step_##name, step_##name##_work, &mo, nx, x0, p, np_ctrl, c, ncoef, levels, n_pp, \
                    breaks, coefs, pos_coefs, start, T_c, n_ctrl, every, sub, rtol, atol, tol_scale, io, nxc, xc0, \
                    ny, delay, sensor, noise, exported, exported_ctx, out_x, out_xc, out_y, level, info); \
    monitor_close(&mo);                                                                  \
    return r;                                                                            \
  }                                                                                      \
  long wmrsab_stiff_##name(const double* p, const double* d0, double* L, long cap) {       \
    return linear_part(stiff_##name, stiff_##name##_work, stiff_##name##_sparsity_out(0), p, d0, \
                       L, cap);                                                          \
  }                                                                                      \
  int wmrsab_outputs_##name(int nx, int ny, long n, const double* ts, const double* xs,  \
                            const double* p, long n_pp, const double* breaks,            \
                            const double* coefs, double* ys) {                           \
    return eval_outputs(outputs_##name, outputs_##name##_work, nx, ny, n, ts, xs, p,     \
                        n_pp, breaks, coefs, ys);                                        \
  }

#include "wmrsab_variants.h" /* VARIANT(name) for every emitted loop: written by derive/ */

/* One period of the discrete controller (derive/sampled.py): y_k and xc_{k+1} from xc_k, the
 * measurement m_k, q_ref(t_k) and the path data d(t_k). Sizes are the emitted function's (model.json
 * "controller"). Returns non-zero if out of memory or the evaluation failed. */
int wmrsab_controller_step(double t, const double* xc, const double* m, const double* q_ref, const double* p,
                           const double* d, double T_c, double* y, double* xc_next) {
  struct Work w;
  int flag;
  if (work_open(&w, controller_step_work, 0)) return 2;
  w.arg[0] = &t; w.arg[1] = xc; w.arg[2] = m; w.arg[3] = q_ref; w.arg[4] = p; w.arg[5] = d; w.arg[6] = &T_c;
  w.res[0] = y; w.res[1] = xc_next;
  FTZ_ON();
  flag = controller_step(w.arg, w.res, w.iw, w.w, 0);
  FTZ_OFF();
  work_close(&w);
  return flag;
}

/* q_ref(t) of the reference generator, for the loops that step in Python (MuJoCo): see reference_at.
 * Returns non-zero if out of memory or the evaluation failed. */
int wmrsab_reference_at(double t, const double* start, double* heading, const double* p, long n_pp,
                        const double* breaks, const double* coefs, const double* pos_coefs, double* d,
                        double* q_ref) {
  struct Work g;
  const struct Path path = {n_pp, breaks, coefs, pos_coefs, start};
  int flag;
  if (work_open(&g, reference_posture_work, 0)) return 2;
  FTZ_ON();
  flag = reference_at(&g, &path, p, t, heading, d, q_ref);
  FTZ_OFF();
  work_close(&g);
  return flag;
}
