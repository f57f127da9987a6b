"""The controller on an independent 3D plant: the MJCF from the scenario (model), the loop with the
motors and the compiled controller (sim), a closed-form check (checks); its report section is
report/mujoco.py. Needs wmrsab[mujoco]."""

SLIP_FLAG = 0.10  # a wheel slip ratio above this is flagged in the report and on the slip figure
