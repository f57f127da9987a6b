"""The unit and meaning of every named series a run writes (states and outputs of every loop, and
the MuJoCo plant's extra columns), emitted into model.json so that `columns.json` and the docs say
what each column of `series.csv` is. A name no entry covers stops `python -m derive`."""

from __future__ import annotations

import re


class UndocumentedSeries(Exception):
    """A state or output without a unit and meaning (python -m derive exits 2 naming it)."""


MUJOCO_EXTRA = ("slip_ratio", "mu_used")  # columns only the MuJoCo plant writes

# name (or a regular expression for a family) -> (unit, meaning)
SERIES: dict[str, tuple[str, str]] = {
    "t": ("s", "time"),
    "x": ("m", "robot position x"),
    "y": ("m", "robot position y"),
    "theta": ("rad", "robot heading, as integrated (not wrapped)"),
    "h1": ("m", "distance travelled, the integral of v"),
    "h1_odo": ("m", "the sampled controller's own h1: the forward-Euler integral of the measured v (odometry)"),
    "v": ("m/s", "robot linear speed"),
    "w": ("rad/s", "robot angular speed"),
    "i1": ("A", "left armature current"),
    "i2": ("A", "right armature current"),
    "x_ref": ("m", "reference position x"),
    "y_ref": ("m", "reference position y"),
    "theta_ref": ("rad", "reference heading, as integrated"),
    "h1_ref": ("m", "reference distance v_ref t (ASGRC)"),
    "h_d1": ("m", "desired task coordinate h_d1, the integral of the kinematic law's v_c (22)"),
    "h_d2": ("rad", "desired task coordinate h_d2, the integral of the kinematic law's w_c (22)"),
    r"z1_[12]": ("m s | rad s", "augmented state z1 (integral of e) of channel 1 | 2"),
    r"thetahat[12]_\d+": ("V per regressor unit", "Taylor coefficient estimate Theta_hat (42) of channel 1 | 2"),
    "J_e1": ("m^2 s", "running integral of (77): T e1 at the end"),
    "J_e2": ("rad^2 s", "running integral of (78): T e2 at the end"),
    "J_e3": ("(m^2 + rad^2) s", "running integral of (79): T e3 at the end"),
    "J_e4": ("(m^2 + rad^2)/s", "running integral of (80): T e4 at the end"),
    "e_p1": ("m", "posture error (17), along the robot's heading"),
    "e_p2": ("m", "posture error (17), across the robot's heading"),
    "e_p3": ("rad", "heading error (17) theta_ref - theta, as integrated (not wrapped)"),
    "e1": ("m", "task error e = h - h_d, channel 1"),
    "e2": ("rad", "task error e = h - h_d, channel 2"),
    "edot1": ("m/s", "task error rate, channel 1"),
    "edot2": ("rad/s", "task error rate, channel 2"),
    "U1": ("V", "left motor voltage applied (clipped at U_max with simulation.saturation)"),
    "U2": ("V", "right motor voltage applied"),
    "U1_raw": ("V", "left motor voltage the law (63) asks for"),
    "U2_raw": ("V", "right motor voltage the law (63) asks for"),
    "V_k": ("-", "kinematic Lyapunov function (24)"),
    "V3_track": ("-", "tracking part of the Lyapunov function (60)"),
    r"thetahat_norm[12]": ("V per regressor unit", "norm of Theta_hat, channel 1 | 2"),
    r"H[12]": ("V", "lumped dynamics H (35), channel 1 | 2"),
    r"H_hat[12]": ("V", "Taylor estimate H_hat (42), channel 1 | 2"),
    "hd_dot1": ("m/s", "desired task rate, channel 1"),
    "hd_dot2": ("rad/s", "desired task rate, channel 2"),
    "hd_ddot1": ("m/s^2", "desired task acceleration, channel 1"),
    "hd_ddot2": ("rad/s^2", "desired task acceleration, channel 2"),
    r"tau_R[12]": ("N m", "wheel torque from the armature current, left | right"),
    "v_ref": ("m/s", "reference linear speed"),
    "w_ref": ("rad/s", "reference angular speed"),
    r"tau[12]": ("N m", "wheel torque command, left | right (ASMDAC, ASGRC)"),
    r"tau_h[12]": ("N m", "ASGRC torque in the task coordinates, channel 1 | 2"),
    r"s[12]": ("-", "ASMDAC sliding variable, channel 1 | 2"),
    r"eta2_[12]": ("-", "ASMDAC term eta_2 of (81), channel 1 | 2"),
    "xi1": ("-", "ASMDAC auxiliary state xi_1"),
    r"D_hat[12]": ("-", "ASMDAC lumped disturbance estimate, channel 1 | 2"),
    "k_hat": ("-", "ASMDAC adaptive gain"),
    r"ec0_[12]": ("-", "ASMDAC initial error e_c(0), channel 1 | 2"),
    r"theta_hat[0-2]": ("-", "ASGRC switching gain estimate theta_hat_j (93)"),
    "gamma_hat": ("-", "ASGRC gain gamma (93)"),
    r"F_x[12]": ("N", "longitudinal ground force on the left | right wheel that rolling needs: tau_R / r_w"),
    "F_lat": ("N", "lateral ground force on the axle that rolling needs: -lambda of (27), both wheels"),
    r"N[12]": ("N", "normal force on the left | right wheel (weight and inertial force at the height h_c)"),
    "N_castor": ("N", "normal force on the front castor (< 0: the front would lift)"),
    "mu_required": (
        "-",
        "friction coefficient rolling without slip needs: the larger wheel's |tangential| / normal force",
    ),
    "mu_used": ("-", "MuJoCo: largest |tangential| / normal contact force of a wheel since the previous sample"),
    "slip_ratio": ("-", "MuJoCo: largest wheel slip ratio |r_w phi' - v| / |v| since the previous sample"),
}


def describe(name: str) -> tuple[str, str]:
    """(unit, meaning) of one series name; KeyError naming it when no entry covers it."""
    if name in SERIES:
        return SERIES[name]
    for pattern, doc in SERIES.items():
        if re.fullmatch(pattern, name):
            return doc
    raise UndocumentedSeries(f"derive/series.py: no unit or meaning for the series {name!r}")


def documented(names: list[str]) -> dict[str, dict[str, str]]:
    """model.json's "series": unit and meaning of each name."""
    return {n: dict(zip(("unit", "meaning"), describe(n))) for n in names}
