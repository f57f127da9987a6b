/* The MuJoCo plant's compiled loop (hold.c, loop.c): their shared types. The Python side declares
 * the same structs (wmrsab/mujoco/stepper.py). */
#ifndef WMRSAB_MUJOCO_HOLD_H
#define WMRSAB_MUJOCO_HOLD_H
#include <mujoco/mujoco.h>

typedef struct {
  double decay, emf, torque_per_amp, R_m, I_max, U_max, dt, w;
  double a1[3], b1[3];
  int current_limit, saturation, sub;
  int dof[2], wheel_geom[2], ground;
} wmrsab_hold_cfg;

typedef struct {
  double i_arm[2];
  double peak_I, mu_window, peak_mu_used;
  double contacts[4]; /* [normal, |tangential|] of the left, then the right wheel */
} wmrsab_hold_state;

void wmrsab_mujoco_hold(const mjModel *m, mjData *d, const wmrsab_hold_cfg *c, wmrsab_hold_state *s,
                        const double U[2], const double tau_v[2], double t);
#endif
