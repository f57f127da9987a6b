"""What `wmrsab analyse` prints and draws of a Linearisation: the modes, the period bound, the delay
margin, and the spectral radius of the sampled loop against the control period."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from wmrsab import figures
from wmrsab.analysis import HEADINGS, Linearisation, bounds_over_headings

CURVE = np.geomspace(1e-4, 0.2, 160)  # s: the periods the figure draws
DELAYS = (0, 1, 2)  # the delays drawn beside each other


def period_of(lin: Linearisation) -> float:
    """The scenario's control period, 0 for the continuous controller."""
    return float(lin.scenario.controller.period)


def lines(lin: Linearisation) -> list[str]:
    """The analysis in lines of text (the command's output, the docs' example)."""
    sc = lin.scenario
    eq = lin.equilibrium
    out = [
        (
            f"linearised at the equilibrium on the {sc.reference.shape} (v = {eq['v']:g} m/s, w = {eq['w']:g} rad/s, "
            f"reference heading {lin.heading:.4g} rad): disturbances off, saturation and current limit inactive; "
            f"U = [{eq['thetahat1_0']:.4g}, {eq['thetahat2_0']:.4g}] V, i = [{eq['i1']:.4g}, {eq['i2']:.4g}] A"
        ),
        (
            f"the higher Taylor coefficients are a continuum of equilibria: held at their {lin.at} values and left out "
            f"({len(lin.state_names) - len(lin.names)} states); {len(lin.names)} transverse states"
        ),
    ]
    out += steady_above_U_max(lin)
    if sc.simulation.switching == "sign":
        out.append("the sign term of (63) has no slope: a bounded ±rho switching, outside the linear loop")
    modes = lin.modes
    slow, fast = modes[0], modes[-1]
    out += [
        f"slowest mode: {slow.describe()}",
        f"fastest mode: {fast.describe()}",
        (
            f"continuous loop: {'stable' if slow.eigenvalue.real < 0 else 'NOT stable'} "
            f"({len(modes)} eigenvalues, largest real part {slow.eigenvalue.real:.4g} 1/s)"
        ),
    ]
    for name, m in zip(("U1 (left)", "U2 (right)"), lin.channel_margins()):
        out.append(
            f"continuous loop broken at {name}, the other closed: phase margin {m['phase_margin']:.4g} deg at "
            f"{m['crossover']:.4g} rad/s, so a delay margin of {m['delay_margin'] * 1e3:.4g} ms; gain margin "
            f"{m['gain_margin']:.3g}"
        )
    bound = lin.period_bound()
    out.append(f"period bound (spectral radius of the sampled loop reaches 1): {_ms(bound)}")
    for d in DELAYS[1:]:
        out.append(f"period bound with {d} period{'s' * (d > 1)} of delay: {_ms(lin.period_bound(d))}")
    if sc.reference.shape == "circle":
        low, high = bounds_over_headings(lin)
        out.append(
            f"over {HEADINGS} headings of the circle (the friction (70) acts in the world frame): "
            f"{_ms(low)} to {_ms(high)}"
        )
    T_c = period_of(lin)
    if T_c > 0:
        rho = lin.spectral_radius(T_c, sc.controller.delay)
        margin = lin.delay_margin(T_c)
        out.append(
            f"at the scenario's period {T_c * 1e3:g} ms (delay {sc.controller.delay}): spectral radius {rho:.6f}, "
            f"{bound / T_c:.3g} x below the bound; delay margin "
            + ("none (unstable without delay)" if margin is None else f"{margin} periods ({margin * T_c * 1e3:g} ms)")
        )
    else:
        out.append("the scenario's controller is continuous ([controller] period = 0): no delay margin to state")
    return out


def steady_above_U_max(lin: Linearisation) -> list[str]:
    """A line when the steady voltage (Theta_hat_i0 at the equilibrium) exceeds U_max."""
    eq, U_max = lin.equilibrium, lin.scenario.motor.U_max
    steady = max(abs(eq["thetahat1_0"]), abs(eq["thetahat2_0"]))
    if steady <= U_max:
        return []
    return [
        (
            f"wmrsab: warning: the steady motion needs |U| = {steady:.4g} V, above U_max = {U_max:g} V: with saturation "
            "on, the loop cannot settle at this equilibrium"
        )
    ]


def _ms(T: float) -> str:
    return "none below 2 s" if math.isinf(T) else f"{T * 1e3:.4g} ms"


def figure(lin: Linearisation, path: Path) -> Path:
    """Spectral radius against T_c for 0, 1, 2 periods of delay, the bound and the scenario's period
    marked; below it, ln(rho) / T_c, the slowest decay rate per second (rho stays near 1 at short
    periods, where it is 1 + T_c lambda_slow: the rate shows what the radius hides)."""
    fig, (top, rate) = figures.subplots(2, 1, figsize=(7.5, 6.5), sharex=True)
    for d in DELAYS:
        rho = np.array([lin.spectral_radius(T, d) for T in CURVE])
        label = f"delay {d} period{'s' * (d != 1)}"
        top.plot(CURVE * 1e3, rho, color=f"C{d}", label=label)
        rate.plot(CURVE * 1e3, np.log(rho) / CURVE, color=f"C{d}", label=label)
    top.axhline(1.0, color="k", lw=0.8, ls=":")
    rate.axhline(0.0, color="k", lw=0.8, ls=":")
    bound = lin.period_bound()
    T_c = period_of(lin)
    for ax in (top, rate):
        if math.isfinite(bound):
            ax.axvline(bound * 1e3, color="C3", ls="--", label=f"period bound {bound * 1e3:.4g} ms (no delay)")
        if T_c > 0:
            ax.axvline(T_c * 1e3, color="k", ls="-.", label=f"scenario's period {T_c * 1e3:g} ms")
        ax.set_xscale("log")
        ax.grid(alpha=0.3)
    top.set_ylim(0.95, 1.5)
    rate.set_ylim(-1.0, 3.0)
    rate.set_xlabel("control period T_c (ms)")
    top.set_ylabel("spectral radius ρ of the period map")
    rate.set_ylabel("ln(ρ) / T_c (1/s)")
    top.legend(fontsize=8, loc="upper left")
    top.set_title("The sampled loop linearised at its equilibrium: stable where ρ < 1")
    return figures.save(fig, path)
