/* One control period of the MuJoCo plant with the voltages held: wmrsab/mujoco/sim.py's
 * _Plant.hold_python and _Plant.watch in C, operation for operation (that Python is the reference:
 * tests/test_mujoco.py runs both). loop.c calls it once per period. Per MuJoCo step: the armature currents exact over
 * the step with the wheel speeds frozen, the wheel torques, the chassis disturbance (74) at O_p,
 * mj_step, then the dense peaks (|i| and the friction the wheel contacts use). */
#include <math.h>
#include "hold.h"

static double applied(const wmrsab_hold_cfg *c, double U, double E) {
  if (!c->current_limit) return U;
  U = fmin(fmax(U, E - c->R_m * c->I_max), E + c->R_m * c->I_max);
  return c->saturation ? fmin(fmax(U, -c->U_max), c->U_max) : U;
}

static void wheel_contacts(const mjModel *m, const mjData *d, const wmrsab_hold_cfg *c, double out[4]) {
  double total[2][3] = {{0, 0, 0}, {0, 0, 0}}, f[6];
  for (int k = 0; k < d->ncon; k++) {
    const mjContact *con = d->contact + k;
    int g1 = con->geom[0], g2 = con->geom[1];
    if (g1 != c->ground && g2 != c->ground) continue;
    for (int n = 0; n < 2; n++) {
      int g = c->wheel_geom[n];
      if (g1 != g && g2 != g) continue;
      mj_contactForce(m, d, k, f);
      for (int j = 0; j < 3; j++) { /* frame^T f: the force on geom2 in the world frame */
        double world = con->frame[j] * f[0] + con->frame[3 + j] * f[1] + con->frame[6 + j] * f[2];
        total[n][j] += g2 == g ? world : -world;
      }
    }
  }
  for (int n = 0; n < 2; n++) {
    out[2 * n] = total[n][2];
    out[2 * n + 1] = hypot(total[n][0], total[n][1]);
  }
}

static void watch(const mjModel *m, const mjData *d, const wmrsab_hold_cfg *c, wmrsab_hold_state *s) {
  s->peak_I = fmax(s->peak_I, fmax(fabs(s->i_arm[0]), fabs(s->i_arm[1])));
  wheel_contacts(m, d, c, s->contacts);
  for (int n = 0; n < 2; n++) {
    double normal = s->contacts[2 * n], tangential = s->contacts[2 * n + 1];
    if (normal > 0) s->mu_window = fmax(s->mu_window, tangential / normal);
  }
  s->peak_mu_used = fmax(s->peak_mu_used, s->mu_window);
}

/* U (and tau_v, the voltage disturbance (75) at t) held over cfg->sub MuJoCo steps from time t. */
void wmrsab_mujoco_hold(const mjModel *m, mjData *d, const wmrsab_hold_cfg *c, wmrsab_hold_state *s,
                        const double U[2], const double tau_v[2], double t) {
  for (int j = 0; j < c->sub; j++) {
    for (int n = 0; n < 2; n++) {
      double emf = c->emf * d->qvel[c->dof[n]];
      double i_ss = (applied(c, U[n], emf + tau_v[n]) - tau_v[n] - emf) / c->R_m;
      s->i_arm[n] = i_ss + (s->i_arm[n] - i_ss) * c->decay;
      d->ctrl[n] = c->torque_per_amp * s->i_arm[n];
    }
    double sn = sin(c->w * (t + j * c->dt));
    d->qfrc_applied[0] = -(c->a1[0] + c->b1[0] * sn);
    d->qfrc_applied[1] = -(c->a1[1] + c->b1[1] * sn);
    d->qfrc_applied[5] = -(c->a1[2] + c->b1[2] * sn);
    mj_step(m, d);
    watch(m, d, c, s);
  }
}
