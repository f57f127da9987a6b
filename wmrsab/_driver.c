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

/* Returns the number of samples written after the initial one (n_out when the run completed);
 * *bad_step receives the index of the failing step, or -1. */
static long run(eval_t f, work_t wk, int nx, const double* x0, const double* p, const double* c,
                double t0, double h, long n_out, long sub, double* out, long* bad_step) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  wk(&sz_arg, &sz_res, &sz_iw, &sz_w);
  casadi_int* iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  casadi_real* w = malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  const casadi_real** arg = malloc(sizeof(casadi_real*) * (sz_arg > 5 ? sz_arg : 5));
  casadi_real** res = malloc(sizeof(casadi_real*) * (sz_res > 1 ? sz_res : 1));
  double* x = malloc(sizeof(double) * nx);
  double* xn = malloc(sizeof(double) * nx);
  double t;
  long k, j, done = 0;
  int i, ok = 1;
  memcpy(x, x0, sizeof(double) * nx);
  memcpy(out, x0, sizeof(double) * nx);
  *bad_step = -1;
  for (k = 1; k <= n_out && ok; ++k) {
    for (j = 0; j < sub; ++j) {
      long n = (k - 1) * sub + j;
      t = t0 + (double)n * h; /* no accumulated round-off in t */
      arg[0] = &t; arg[1] = x; arg[2] = &h; arg[3] = p; arg[4] = c;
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

/* y_k = outputs(t_k, x_k, p) for k < n. */
static int eval_outputs(eval_t f, work_t wk, int nx, int ny, long n, const double* ts,
                        const double* xs, const double* p, double* ys) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  long k;
  int flag = 0;
  wk(&sz_arg, &sz_res, &sz_iw, &sz_w);
  casadi_int* iw = malloc(sizeof(casadi_int) * (sz_iw > 0 ? sz_iw : 1));
  casadi_real* w = malloc(sizeof(casadi_real) * (sz_w > 0 ? sz_w : 1));
  const casadi_real** arg = malloc(sizeof(casadi_real*) * (sz_arg > 3 ? sz_arg : 3));
  casadi_real** res = malloc(sizeof(casadi_real*) * (sz_res > 1 ? sz_res : 1));
  for (k = 0; k < n && !flag; ++k) {
    arg[0] = ts + k; arg[1] = xs + k * nx; arg[2] = p;
    res[0] = ys + k * ny;
    flag = f(arg, res, iw, w, 0);
  }
  free(iw); free(w); free(arg); free(res);
  return flag;
}

#define VARIANT(name)                                                                          \
  long wmrsab_run_##name(int nx, const double* x0, const double* p, const double* c,         \
                         double t0, double h, long n_out, long sub, double* out,             \
                         long* bad_step) {                                                   \
    return run(step_##name, step_##name##_work, nx, x0, p, c, t0, h, n_out, sub, out,        \
               bad_step);                                                                    \
  }                                                                                          \
  int wmrsab_outputs_##name(int nx, int ny, long n, const double* ts, const double* xs,      \
                            const double* p, double* ys) {                                   \
    return eval_outputs(outputs_##name, outputs_##name##_work, nx, ny, n, ts, xs, p, ys);    \
  }

VARIANT(derived)
VARIANT(printed)
VARIANT(asmdac)
VARIANT(asgrc)
