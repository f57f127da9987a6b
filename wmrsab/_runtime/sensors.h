/* The sampled loop's sensor model (docs/sampled.md): what the controller measures at update k, from
 * both encoders' counts and a pose. One source for the simulation (driver.c includes it) and for an
 * export, which copies it as wmrsab_sensors.h so that firmware runs the measurement path the
 * simulation validated. Define WMRSAB_SENSOR_REAL, WMRSAB_SENSOR_COS and WMRSAB_SENSOR_SIN to use
 * another type than double (a float build: float, cosf, sinf). Only <math.h>; no globals. */
#ifndef WMRSAB_SENSORS_H
#define WMRSAB_SENSORS_H
#include <math.h>
#ifndef WMRSAB_SENSOR_REAL
#define WMRSAB_SENSOR_REAL double
#define WMRSAB_SENSOR_COS cos
#define WMRSAB_SENSOR_SIN sin
#endif

/* The sensor's memory between updates; wmrsab_sensor_measure sets it at k = 0. */
typedef struct {
  long counts[2];            /* [1] both wheels' counts at the last update (1 = left, 2 = right) */
  WMRSAB_SENSOR_REAL x, y;   /* [m] the odometry's position */
  WMRSAB_SENSOR_REAL theta;  /* [rad] the odometry's heading */
} wmrsab_sensor_memory;

/* m = [x, y, theta, v, w] at update k (k = 0 first). cfg: counts per wheel revolution (0: the wheel
 * speeds omega are read instead), pose source (0: pose as given, 1: odometry from pose at k = 0),
 * r_w [m], b [m] (half the track). counts: both encoders' counts (a difference over one period is
 * what is read: a counter that wraps around is fine); omega: both wheel speeds [rad/s]; pose: [x, y
 * [m], theta [rad]]; noise: 5 values added to x, y, theta and both wheel speeds (NULL: none). The
 * wheel speeds are count differences over the period (0 at k = 0: at rest), v and w follow from
 * rolling without slip, the odometry pose by Euler from them. */
static inline void wmrsab_sensor_measure(const WMRSAB_SENSOR_REAL* cfg, wmrsab_sensor_memory* st, long k,
                                         WMRSAB_SENSOR_REAL T_c, const WMRSAB_SENSOR_REAL* pose,
                                         const long* counts, const WMRSAB_SENSOR_REAL* omega,
                                         const WMRSAB_SENSOR_REAL* noise, WMRSAB_SENSOR_REAL* m) {
  const WMRSAB_SENSOR_REAL two_pi = (WMRSAB_SENSOR_REAL)6.283185307179586, per_rev = cfg[0], r_w = cfg[2], b = cfg[3];
  WMRSAB_SENSOR_REAL om[2];
  int i;
  for (i = 0; i < 2; ++i) {
    if (per_rev > 0) {
      /* the difference in unsigned arithmetic: right across a wrap of the counter */
      long moved = (long)((unsigned long)counts[i] - (unsigned long)st->counts[i]);
      om[i] = k == 0 ? (WMRSAB_SENSOR_REAL)0 : (WMRSAB_SENSOR_REAL)moved * two_pi / (per_rev * T_c);
      st->counts[i] = counts[i];
    } else {
      om[i] = omega[i];
    }
    if (noise) om[i] += noise[3 + i];
  }
  m[3] = r_w * (WMRSAB_SENSOR_REAL)0.5 * (om[1] + om[0]);
  m[4] = r_w * (om[1] - om[0]) / ((WMRSAB_SENSOR_REAL)2 * b);
  if (cfg[1] > 0) { /* odometry: the start is known, the rest is dead reckoning */
    if (k == 0) {
      st->x = pose[0]; st->y = pose[1]; st->theta = pose[2];
    } else {
      st->x += T_c * m[3] * WMRSAB_SENSOR_COS(st->theta);
      st->y += T_c * m[3] * WMRSAB_SENSOR_SIN(st->theta);
      st->theta += T_c * m[4];
    }
    m[0] = st->x; m[1] = st->y; m[2] = st->theta;
  } else {
    for (i = 0; i < 3; ++i) m[i] = pose[i] + (noise ? noise[i] : (WMRSAB_SENSOR_REAL)0);
  }
}
#endif
