"""A 3D multibody model of the robot for MuJoCo, generated from a scenario (never a fixed file).

Chassis: a free body of mass m_c with its centre of mass d ahead of the axle midpoint O_p, h_c
above the ground, and yaw inertia I_w about it. Two driven wheels (radius r_w, at +-b on the axle; 1 = left at +b) on hinge
joints whose armature and damping are the motor rotor's reflected inertia J_m / r_g^2 and damping
B_m / r_g^2, so the wheel side of the motor model (32) is the joint itself. Two castors are spheres with
frictionless contact (normal force only: a free-swivelling castor with no drag): the front one at
x_castor carries the load, the rear one is a tip guard TIP_CLEARANCE above the ground (it touches
only when the front lifts), so the weight rests on three points as derive/traction.py assumes. The
ground is a plane with Coulomb friction ground.mu, gravity ground.g.

The friction (70), f_v q' + f_c sgn(q'), acts on the world-frame velocity of O_p and the yaw rate:
it is the free joint's damping (f_v) and dry friction loss (f_c), whose translational dofs are
exactly the world-frame velocity of the body origin O_p (their vertical and roll/pitch parts are
negligible against the contact forces).
"""

from __future__ import annotations

from dataclasses import dataclass

from wmrsab.scenario import Scenario

WHEEL_MASS = 0.05  # kg each: MuJoCo needs a mass; 0.3 % of the chassis, absent from the analytic plant
WHEEL_WIDTH = 0.004  # m: a wide wheel touches at two points that scrub when it turns (at 2 cm: +0.9 N m of yaw
# resistance at w = 0.1 rad/s, measured, which the analytic plant (27) does not have)
CASTOR_RADIUS = 0.03
TIP_CLEARANCE = 0.005  # m: the rear castor's gap to the ground when the robot stands level
TIMESTEP = 0.001  # s


@dataclass(frozen=True)
class Geometry:
    """Numbers the MJCF is built from (kept for the tests that compare it with the scenario)."""

    m_c: float
    I_w: float
    d: float
    b: float
    r_w: float
    armature: float
    damping: float


def geometry(sc: Scenario) -> Geometry:
    r, m = sc.robot, sc.motor
    return Geometry(r.m_c, r.I_w, r.d, r.b, r.r_w, m.J_m / m.r_g**2, m.B_m / m.r_g**2)


def _reference_markers(sc: Scenario, n: int = 80) -> str:
    """Flat red discs along the scenario's reference path over [0, T] (visual only: no contact,
    no mass), for the frames; any shape (the reference robot integrated from its generated speeds)."""
    from wmrsab.reference import build, trajectory

    q, _ = trajectory(sc, build(sc), sc.simulation.T / (4 * n), 4 * n)
    return "\n    ".join(
        f'<geom type="cylinder" size="0.02 0.001" pos="{x} {y} 0.001" '
        'rgba="0.9 0.1 0.1 1" contype="0" conaffinity="0" group="1"/>'
        for x, y in q[::4, :2]
    )


def mjcf(sc: Scenario) -> str:
    """The MJCF text of the robot on a plane, the body frame origin at O_p (axle midpoint)."""
    g = geometry(sc)
    z_axle = g.r_w
    front, rear = sc.robot.x_castor, -0.2  # castor positions along the body x axis
    z_castor = CASTOR_RADIUS - z_axle  # castor centres so that they touch the ground when level
    mu = sc.ground.mu
    # roll/pitch inertias do not enter the planar dynamics; 0.6 I_w each satisfies the triangle
    # inequality of a rigid body's principal inertias (MuJoCo checks it)
    i_lat = 0.6 * g.I_w
    wheel_i_spin = 0.5 * WHEEL_MASS * g.r_w**2
    wheel_i_tilt = 0.25 * WHEEL_MASS * g.r_w**2
    wheels = ""
    for name, y in (("left", g.b), ("right", -g.b)):
        wheels += f"""
      <body name="wheel_{name}" pos="0 {y} 0">
        <joint name="{name}" type="hinge" axis="0 1 0" armature="{g.armature}" damping="{g.damping}"/>
        <inertial pos="0 0 0" mass="{WHEEL_MASS}" diaginertia="{wheel_i_tilt} {wheel_i_spin} {wheel_i_tilt}"/>
        <geom type="cylinder" size="{g.r_w} {WHEEL_WIDTH / 2}" euler="1.5707963267948966 0 0" friction="{mu} 0.005 0.0001"
              condim="3" rgba="0.1 0.1 0.1 1"/>
      </body>"""
    return f"""<mujoco model="wmrsab">
  <compiler angle="radian"/>
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic" gravity="0 0 {-sc.ground.g}"/>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="0"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512" rgb1="0.85 0.85 0.85" rgb2="0.7 0.7 0.7"/>
    <material name="grid" texture="grid" texrepeat="10 10"/>
  </asset>
  <worldbody>
    <light pos="0 0 6" dir="0 0 -1" directional="true"/>
    {_reference_markers(sc)}
    <geom name="ground" type="plane" size="20 20 0.1" material="grid" friction="{mu} 0.005 0.0001"/>
    <body name="chassis" pos="{sc.initial.q[0]} {sc.initial.q[1]} {z_axle}" euler="0 0 {sc.initial.q[2]}">
      <joint name="base" type="free" damping="{sc.robot.f_v}" frictionloss="{sc.robot.f_c}"/>
      <inertial pos="{g.d} 0 {sc.robot.h_c - z_axle}" mass="{g.m_c}" diaginertia="{i_lat} {i_lat} {g.I_w}"/>
      <geom type="box" size="{(front - rear) / 2} {g.b - WHEEL_WIDTH} 0.03" pos="{(front + rear) / 2} 0 0.05" rgba="0.2 0.4 0.8 1"
            contype="0" conaffinity="0" mass="0"/>
      <geom name="castor_front" type="sphere" size="{CASTOR_RADIUS}" pos="{front} 0 {z_castor}" condim="1" priority="1" rgba="0.5 0.5 0.5 1" mass="0"/>
      <geom name="castor_rear" type="sphere" size="{CASTOR_RADIUS}" pos="{rear} 0 {z_castor + TIP_CLEARANCE}" condim="1" priority="1" rgba="0.5 0.5 0.5 1" mass="0"/>{wheels}
    </body>
  </worldbody>
  <actuator>
    <motor name="tau_left" joint="left" gear="1"/>
    <motor name="tau_right" joint="right" gear="1"/>
  </actuator>
</mujoco>
"""
