/* Runs the whole horizon of a closed loop in compiled code: fixed-step integration with the
 * generated one-step map, outputs decimated every `sub` steps, stop at the first non-finite or
 * blown-up state. Linked with the CasADi-generated wmrsab_model.c. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "wmrsab_model.h"

typedef int (*eval_t)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);
typedef int (*work_t)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);

#define BLOWUP 1e9
#define ND 6       /* the reference data input d: the first three derivatives of x(t), y(t) of a path */
#define PP_ORDER 5 /* coefficients per polynomial piece of each d component (degree 4) */

/* d(t) from a piecewise polynomial: n pieces, breaks[n + 1], coefs[n][ND][PP_ORDER] (highest power
 * first, in t - breaks[i]); zeros when n == 0 (closed-form references need no data). */
static void pp_eval(long n, const double* breaks, const double* coefs, double t, double* d) {
  long lo = 0, hi = n - 1, mid;
  int j, k;
  double u, v;
  const double* c;
  if (n <= 0) {
    for (j = 0; j < ND; ++j) d[j] = 0.0;
    return;
  }
  while (lo < hi) { /* the last piece whose start is <= t */
    mid = (lo + hi + 1) / 2;
    if (breaks[mid] <= t) lo = mid; else hi = mid - 1;
  }
  u = t - breaks[lo];
  for (j = 0; j < ND; ++j) {
    c = coefs + (lo * ND + j) * PP_ORDER;
    v = c[0];
    for (k = 1; k < PP_ORDER; ++k) v = v * u + c[k];
    d[j] = v;
  }
}

/* Returns the number of samples written after the initial one (n_out when the run completed);
 * *bad_step receives the index of the failing step, or -1. */
static long run(eval_t f, work_t wk, int nx, const double* x0, const double* p, const double* c,
                long n_pp, const double* breaks, const double* coefs,
                double t0, double h, long n_out, long sub, double* out, long* bad_step) {
  double dd[3 * ND];
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  wk(&sz_arg, &sz_res, &sz_iw, &sz_w);
  casadi_int* iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  casadi_real* w = malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  const casadi_real** arg = malloc(sizeof(casadi_real*) * (sz_arg > 6 ? sz_arg : 6));
  casadi_real** res = malloc(sizeof(casadi_real*) * (sz_res > 1 ? sz_res : 1));
  double* x = malloc(sizeof(double) * nx);
  double* xn = malloc(sizeof(double) * nx);
  double t;
  long k, j, done = 0;
  int i, ok = 1;
  if (!iw || !w || !arg || !res || !x || !xn) { /* out of memory: say so, never write through NULL */
    free(iw); free(w); free(arg); free(res); free(x); free(xn);
    *bad_step = -1;
    return -1;
  }
  memcpy(x, x0, sizeof(double) * nx);
  memcpy(out, x0, sizeof(double) * nx);
  *bad_step = -1;
  for (k = 1; k <= n_out && ok; ++k) {
    for (j = 0; j < sub; ++j) {
      long n = (k - 1) * sub + j;
      t = t0 + (double)n * h; /* no accumulated round-off in t */
      pp_eval(n_pp, breaks, coefs, t, dd);
      pp_eval(n_pp, breaks, coefs, t + 0.5 * h, dd + ND);
      pp_eval(n_pp, breaks, coefs, t + h, dd + 2 * ND);
      arg[0] = &t; arg[1] = x; arg[2] = &h; arg[3] = p; arg[4] = c; arg[5] = dd;
      res[0] = xn;
      if (f(arg, res, iw, w, 0)) { ok = 0; *bad_step = n; break; }
      for (i = 0; i < nx; ++i) {
        if (!isfinite(xn[i]) || fabs(xn[i]) > BLOWUP) { ok = 0; break; }
      }
      if (!ok) { *bad_step = n; break; }
      memcpy(x, xn, sizeof(double) * nx);
    }
    if (!ok) break;
    memcpy(out + k * nx, x, sizeof(double) * nx);
    done = k;
  }
  free(iw); free(w); free(arg); free(res); free(x); free(xn);
  return done;
}

/* y_k = outputs(t_k, x_k, p, d(t_k)) for k < n. */
static int eval_outputs(eval_t f, work_t wk, int nx, int ny, long n, const double* ts,
                        const double* xs, const double* p, long n_pp, const double* breaks,
                        const double* coefs, double* ys) {
  double d[ND];
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  long k;
  int flag = 0;
  wk(&sz_arg, &sz_res, &sz_iw, &sz_w);
  casadi_int* iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  casadi_real* w = malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  const casadi_real** arg = malloc(sizeof(casadi_real*) * (sz_arg > 4 ? sz_arg : 4));
  casadi_real** res = malloc(sizeof(casadi_real*) * (sz_res > 1 ? sz_res : 1));
  if (!iw || !w || !arg || !res) flag = 2; /* out of memory */
  for (k = 0; k < n && !flag; ++k) {
    pp_eval(n_pp, breaks, coefs, ts[k], d);
    arg[0] = ts + k; arg[1] = xs + k * nx; arg[2] = p; arg[3] = d;
    res[0] = ys + k * ny;
    flag = f(arg, res, iw, w, 0);
  }
  free(iw); free(w); free(arg); free(res);
  return flag;
}

#define VARIANT(name)                                                                      \
  long wmrsab_run_##name(int nx, const double* x0, const double* p, const double* c,     \
                         long n_pp, const double* breaks, const double* coefs,           \
                         double t0, double h, long n_out, long sub, double* out,         \
                         long* bad_step) {                                               \
    return run(step_##name, step_##name##_work, nx, x0, p, c, n_pp, breaks, coefs, t0, h, \
               n_out, sub, out, bad_step);                                               \
  }                                                                                      \
  int wmrsab_outputs_##name(int nx, int ny, long n, const double* ts, const double* xs,  \
                            const double* p, long n_pp, const double* breaks,            \
                            const double* coefs, double* ys) {                           \
    return eval_outputs(outputs_##name, outputs_##name##_work, nx, ny, n, ts, xs, p,     \
                        n_pp, breaks, coefs, ys);                                        \
  }

#include "wmrsab_variants.h" /* VARIANT(name) for every emitted loop: written by derive/ */

/* One control step of the proposed controller outside the closed loop (the MuJoCo plant):
 * Kanayama law (22) then the SAB law (63)/(65) from measured q, h = [h1, theta], h' and the
 * controller's own states h_d, z1, Theta_hat. out = [e_p(3), hd_dot(2), hd_ddot(2), e(2),
 * edot(2), U(2), Theta_hat'(nth)]. Returns non-zero if an evaluation failed. */
static int call(eval_t f, work_t wk, const double** arg, double** res) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  casadi_int* iw;
  double* w;
  int flag;
  wk(&sz_arg, &sz_res, &sz_iw, &sz_w); /* the work the generated function declares */
  iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  w = malloc(sizeof(double) * (sz_w > 0 ? sz_w : 1));
  flag = (iw && w) ? f(arg, res, iw, w, 0) : 2;
  free(iw);
  free(w);
  return flag;
}

int wmrsab_control(const double* q, const double* q_ref, const double* h, const double* hdot,
                   const double* r, const double* p_kin, double t, const double* z1,
                   const double* h_d, const double* theta_hat, const double* p_sab, double* out) {
  const double* arg[8];
  double* res[3];
  double* ep = out;
  double* hd_dot = out + 3;
  double* hd_ddot = out + 5;
  double* e = out + 7;
  double* edot = out + 9;
  double* U = out + 11;
  double V3;
  int i;
  arg[0] = q; arg[1] = q_ref; arg[2] = hdot; arg[3] = r; arg[4] = p_kin;
  res[0] = ep; res[1] = hd_dot; res[2] = hd_ddot;
  if (call(kinematic_law, kinematic_law_work, arg, res)) return 1;
  for (i = 0; i < 2; ++i) {
    e[i] = h_d[i] - h[i];
    edot[i] = hd_dot[i] - hdot[i];
  }
  arg[0] = &t; arg[1] = z1; arg[2] = e; arg[3] = edot; arg[4] = hd_ddot; arg[5] = theta_hat;
  arg[6] = p_sab;
  res[0] = U; res[1] = out + 13; res[2] = &V3;
  return call(sab_law, sab_law_work, arg, res);
}
