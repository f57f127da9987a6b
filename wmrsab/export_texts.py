"""The texts of an export folder beside its C: the replay harness, the Makefile and the README."""

from __future__ import annotations

from typing import Any

from wmrsab.exported import COUNTERS, GUARD, STATUSES

REPLAY_T = 2.0  # s of the simulated run the replay holds (every update)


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
  long k = 0, expected = 0;
  unsigned long step;
  int i, n, status;
  if (argc < 2 || !(f = fopen(argv[1], "r"))) { fprintf(stderr, "usage: harness replay.csv [tol]\n"); return 2; }
  if (!fgets(line, sizeof line, f) || sscanf(line, "# T_c = %lf, steps = %ld", &T_c, &expected) != 2) {
    fprintf(stderr, "no '# T_c = ..., steps = ...' line\n");
    return 2;
  }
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
  if (k != expected) { fprintf(stderr, "replay.csv holds %ld of its %ld steps (cut short?)\n", k, expected); return 1; }
  printf("%ld steps, largest error of U and q_ref relative to 1 + |value|: %.3e (tolerance %.1e)\n", k, worst, tol);
  if (k > 0) time_steps(k < MAX_ROWS ? k : MAX_ROWS, (wmrsab_real)T_c);
  return worst <= tol ? 0 : 1;
}
"""

MAKEFILE = """# make: the harness; make check: replay the simulated run; make sanitize: the same with ASan/UBSan
# every build output goes to build/ (the folder's other files are the sources); make clean removes it
CC ?= gcc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2
SRC = wmrsab_controller.c wmrsab_core.c
B = build
# the replay's tolerance (relative to 1 + |value|) for this precision: @TOL_WHY@
TOL ?= @TOL@

$(B)/harness: harness.c $(SRC) wmrsab_controller.h wmrsab_core.h params.h reference.h
\tmkdir -p $(B)
\t$(CC) $(CFLAGS) -o $@ harness.c $(SRC) -lm
harness: $(B)/harness

check: $(B)/harness
\t./$(B)/harness replay.csv $(TOL)

sanitize: harness.c $(SRC)
\tmkdir -p $(B)
\t$(CC) $(CFLAGS) -g -fsanitize=address,undefined -fno-sanitize-recover=all -o $(B)/harness-san harness.c $(SRC) -lm
\t./$(B)/harness-san replay.csv $(TOL)

controller.o: $(SRC)
\tmkdir -p $(B)
\t$(CC) $(CFLAGS) -c -o $(B)/wmrsab_core.o wmrsab_core.c
\t$(CC) $(CFLAGS) -c -o $(B)/controller.o wmrsab_controller.c

# the controller for a Cortex-M4F (Debian's gcc-arm-none-eabi): code size and stack use
ARM_CC ?= arm-none-eabi-gcc
ARM_FLAGS = -std=c99 -Wall -Wextra -Werror -pedantic -O2 -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -mthumb
m4: $(SRC)
\tmkdir -p $(B)
\t$(ARM_CC) $(ARM_FLAGS) -fstack-usage -fcallgraph-info=su -c -o $(B)/wmrsab_core.m4.o wmrsab_core.c
\t$(ARM_CC) $(ARM_FLAGS) -fstack-usage -fcallgraph-info=su -c -o $(B)/wmrsab_controller.m4.o wmrsab_controller.c
\tarm-none-eabi-size $(B)/wmrsab_core.m4.o $(B)/wmrsab_controller.m4.o
\tcat $(B)/wmrsab_core.m4.su $(B)/wmrsab_controller.m4.su
\tarm-none-eabi-nm -u $(B)/wmrsab_core.m4.o $(B)/wmrsab_controller.m4.o

clean:
\trm -rf $(B)

.PHONY: harness check sanitize controller.o m4 clean
"""


def readme(sc: Any, spec: dict, precision: str, period: float, ref: Any) -> str:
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
- `wmrsab_core.h` / `.c`: CasADi's generated code of `controller_increment` (the step's outputs and
  its states' increments), `reference_posture` and `clock_frequency` (only `<math.h>`);
- `params.h`: the parameters and gains the controller reads, the scenario's (`WMRSAB_PARAMS`);
- `reference.h`: its trajectory (`WMRSAB_REFERENCE`: the start and, for a path given as data, the
  spline's pieces as read-only tables; here {tables});
- `replay.csv`: {REPLAY_T:g} s of a simulated run at T_c = {period:g} s, every update: t, the
  measurement, and the simulated q_ref, U1, U2, U1_raw, U2_raw (exact states and no delay: the
  scenario's sensors and latency are the robot's, the step is the same);
- `harness.c`: steps the controller through the replay and checks U and q_ref (`make check`);
- `wmrsab_sensors.h` (optional): the sensor model the simulation validated (encoder counts to wheel
  and chassis speeds, odometry) and the scenario's settings for it;
- `pil/`: a bare-metal program for QEMU's mps2-an386 (Cortex-M4F): `make pil`, then
  `wmrsab simulate --controller DIR --pil` runs the step on the emulated board, the plant on the host;
- `build/`: everything built from these sources (the harness, the objects, the Cortex-M4F objects
  with their stack usage, `pil.elf`, the library `--controller` loads); `make clean` removes it.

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
`set_pwm` are the board's), measuring through the simulation's own sensor model:

    #include "wmrsab_controller.h"
    #include "wmrsab_sensors.h"  /* optional: counts to wheel and chassis speeds, odometry */
    #include "params.h"          /* WMRSAB_PARAMS */
    #include "reference.h"       /* WMRSAB_REFERENCE */
    #define T_C {period!r}{"f" if precision == "single" else ""}       /* s: the period the controller was exported and verified at */
    static wmrsab_state st;
    static wmrsab_sensor_memory sensors;

    int control_start(void) {{
      wmrsab_real q0[3];
      if (wmrsab_check_params(&WMRSAB_PARAMS)) return -1;   /* a field out of its range */
      read_pose(&q0[0], &q0[1], &q0[2]);                    /* x, y [m], theta [rad] of O_p */
      wmrsab_init(&st, &WMRSAB_PARAMS, &WMRSAB_REFERENCE, q0);
      return 0;
    }}

    void control_tick(unsigned long k) {{                    /* k = 0, 1, 2, ...: t_k = k T_c */
      long counts[2];                                       /* the encoders: 1 = left, 2 = right */
      wmrsab_real pose[3], y[WMRSAB_N_MEASURED];
      wmrsab_measurement m;
      wmrsab_output out;
      read_encoders(&counts[0], &counts[1]);
      read_pose(&pose[0], &pose[1], &pose[2]);              /* the reference's world frame, theta in any branch */
      wmrsab_sensor_measure(WMRSAB_SENSOR_CONFIG, &sensors, (long)k, T_C, pose, counts, 0, 0, y);
      {" ".join(f"m.{n} = y[{i}];" for i, n in enumerate(spec["measured"]))}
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
