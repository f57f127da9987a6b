"""A closed-form check of the MuJoCo plant: equal constant voltages, steady speed."""

from __future__ import annotations

from wmrsab.mujoco.sim import run
from wmrsab.scenario import Scenario, undisturbed, with_changes


def open_loop_check(base: Scenario, volts: float = 5.0) -> dict[str, float]:
    """Equal constant voltages, no friction or disturbance: steady speed on both plants."""
    calm = with_changes(undisturbed(base), {"robot": {"f_v": 0.0, "f_c": 0.0}, "simulation": {"T": 3.0}})
    mj = run(calm, open_loop=(volts, volts))
    m = calm.motor
    closed_form = calm.robot.r_w * m.K_m * volts * m.r_g / (m.R_m * m.B_m + m.K_m * m.K_b)
    return {"volts": volts, "mujoco_v": float(mj["v"][-1]), "analytic_v": closed_form}
