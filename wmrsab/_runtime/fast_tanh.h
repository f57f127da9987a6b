/* Included before the generated code (gcc -include): tanh through exp instead of libm's expm1
 * path, which perf showed as 19 % of a run with the smoothed sign laws. Relative error against
 * libm below 1e-13 (tested): the Taylor series where 1 - 2 / (1 + e^(2|x|)) would cancel. */
#ifndef WMRSAB_FAST_TANH_H
#define WMRSAB_FAST_TANH_H
#include <math.h>

static inline double wmrsab_tanh(double x) {
  double a = fabs(x), y, x2;
  if (a > 20.0) /* tanh rounds to +-1 beyond 18.7; the sign laws' tanh(z / 1e-300) lands here */
    return x < 0 ? -1.0 : 1.0;
  if (a < 0.01) { /* x - x^3/3 + 2x^5/15 - 17x^7/315: the next term is below 3e-17 relative */
    x2 = x * x;
    return x * (1.0 + x2 * (-1.0 / 3.0 + x2 * (2.0 / 15.0 - x2 * (17.0 / 315.0))));
  }
  y = 1.0 - 2.0 / (1.0 + exp(2.0 * a)); /* NaN stays NaN: every comparison above is false */
  return x < 0 ? -y : y;
}

#define tanh wmrsab_tanh
#endif
