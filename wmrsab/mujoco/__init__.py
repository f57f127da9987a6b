"""The controller on an independent 3D plant: the MJCF from the scenario (model), the loop with the
motors and the compiled controller (sim), and its report section (report). Needs wmrsab[mujoco]."""
