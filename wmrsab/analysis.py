"""The loop linearised where it has settled (derive/linearised.py): its modes, the sampled loop's
spectral radius against the control period, the period bound and the delay margin (issue 36).

What is linearised: the closed loop in error coordinates on a constant-speed reference (circle or
line), with the disturbances (74)-(75) off and saturation and the current limit inactive, at its
equilibrium (the steady motion, Theta_hat_i0 the steady voltage). The higher Taylor coefficients
are a continuum of equilibria (they neither move nor move anything there): they are held at a stated
point of it (`at`) and left out, and every spectrum here is the transverse one. The sign term of
(63) (switching = 'sign') has no slope: it is a bounded +-rho switching, not part of the linear
loop; with switching = 'smooth' its slope rho / eps_s is.

The sampled loop's one-period map (U held over T_c, the controller's forward Euler, d periods of
delay) is Phi = e^{A_h T_c} + Gamma_h G + T_c C, its hold discretised exactly (python-control's
zero-order hold); the loop is locally stable at T_c when the spectral radius of Phi is below 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache, cached_property
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab._runtime.generated import model_json
from wmrsab.errors import ScenarioError
from wmrsab.scenario import Scenario, with_changes

SHAPES = ("circle", "line")  # the constant-speed shapes: the loop is autonomous in error coordinates
DELAY_LIMIT = 100  # the delay margin is searched up to this many periods
BOUND_GRID = np.geomspace(1e-4, 2.0, 240)  # s: the periods scanned for the first crossing of 1
HEADINGS = 12  # the headings bounds_over_headings compares (the friction of (70) is world-frame)


@cache
def _functions(root: Path) -> dict[str, Any]:
    """The emitted functions model.json's `linearised` names, by their role (loop, equilibrium,
    sampled); loaded once per process (a tune's worker linearises every candidate)."""
    import casadi as ca

    info = model_json()["linearised"]
    return {role: ca.Function.load(str(root / "casadi" / f"{info[role]}.casadi"))
            for role in ("loop", "equilibrium", "sampled")}  # fmt: skip


def applicable(sc: Scenario) -> None:
    """One line naming the field when the linearisation does not describe the scenario."""
    if sc.reference.shape not in SHAPES:
        raise ScenarioError(
            f"reference.shape: the linearisation needs a constant-speed reference ({' or '.join(SHAPES)}), on which "
            f"the loop settles to an equilibrium; got {sc.reference.shape!r}"
        )
    if sc.simulation.variant != "derived":
        raise ScenarioError(
            "simulation.variant: the linearisation is of the derived plant; the printed matrices (67)-(73) make the "
            "reduced dynamics depend on the heading (a misprint, VERIFICATION.md), so there is no equilibrium"
        )
    if any(sc.gains.e0) or any(sc.gains.edot0):
        raise ScenarioError(
            "gains.e0, gains.edot0: a non-zero Taylor expansion point makes the law read e0 t (it grows): the loop has "
            "no equilibrium; set both to 0 to analyse it"
        )


def linear_scenario(sc: Scenario) -> Scenario:
    """sc as linearised: the disturbances off, saturation and the current limit inactive."""
    zero = {k: [0.0] * len(v) if isinstance(v, tuple) else 0.0 for k, v in vars(sc.disturbance).items()}
    return with_changes(sc, {"disturbance": zero, "simulation": {"saturation": False, "current_limit": False}})


@dataclass(frozen=True)
class Mode:
    """One eigenvalue of the continuous loop and the states that take part in it (participation
    factors: dimensionless, the same whatever the states' units)."""

    eigenvalue: complex
    states: tuple[tuple[str, float], ...]  # (state, share of the participation), largest first

    @property
    def time_constant(self) -> float:
        """1 / |Re lambda| in s (inf for a mode on the imaginary axis)."""
        return math.inf if self.eigenvalue.real == 0 else 1.0 / abs(self.eigenvalue.real)

    def describe(self) -> str:
        lam = self.eigenvalue
        value = f"{lam.real:.4g}" + (f" ± {abs(lam.imag):.4g}j" if abs(lam.imag) > 1e-12 else "")
        moves = ", ".join(f"{n} {share:.0%}" for n, share in self.states)
        return f"λ = {value} 1/s (time constant {self.time_constant:.3g} s): {moves}"


@dataclass(frozen=True)
class Linearisation:
    """The loop of one scenario linearised at its equilibrium, on the transverse states.

    Attributes:
        scenario: the scenario as linearised (linear_scenario).
        names: the transverse states (model.json's error-loop states less the continuum).
        xi: the equilibrium, every error-loop state (state_names).
        A: the continuous loop's Jacobian there; A_h, B_h: the plant with U held (rates, and in U);
            G: the voltages' slope in the states; C: the controller's forward-Euler rates' slope.
        at: where on the Taylor continuum ("start" or "settled"); heading: the reference's (rad).

    Example:
        >>> lin = linearise(wmrsab.paper_scenario())
        >>> print(lin.modes[0].describe())
        λ = -0.1696 ± 0.08609j 1/s (time constant 5.9 s): e_p2 50%, e_p1 41%
        >>> lin.spectral_radius(0.08) > 1  # above the bound
        True
    """

    scenario: Scenario
    state_names: tuple[str, ...]
    names: tuple[str, ...]
    xi: np.ndarray = field(repr=False)
    A: np.ndarray = field(repr=False)
    A_h: np.ndarray = field(repr=False)
    B_h: np.ndarray = field(repr=False)
    G: np.ndarray = field(repr=False)
    C: np.ndarray = field(repr=False)
    at: str = "start"
    heading: float = 0.0  # rad: the reference's heading the matrices are at (by default its start)
    p: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)  # the functions' parameter input

    def turned_to(self, heading: float) -> Linearisation:
        """The same scenario and point of the Taylor continuum, linearised at another heading."""
        free = np.array([self.equilibrium[n] for n in model_json()["linearised"]["free"]])
        return _evaluate(self.scenario, self.p, free, heading, self.at)

    @property
    def equilibrium(self) -> dict[str, float]:
        return dict(zip(self.state_names, (float(v) for v in self.xi)))

    @cached_property
    def modes(self) -> tuple[Mode, ...]:
        """Every eigenvalue of A, slowest (largest real part) first, with its participating states."""
        lam, right = np.linalg.eig(self.A)
        left = np.linalg.inv(right)  # rows: the left eigenvectors, scaled so that left @ right = I
        out = []
        for k in np.argsort(-lam.real, kind="stable"):
            part = np.abs(right[:, k] * left[k, :])
            part = part / part.sum()
            top = [(self.names[i], float(part[i])) for i in np.argsort(-part)[:3] if part[i] >= 0.1]
            out.append(Mode(complex(lam[k]), tuple(top)))
        return tuple(out)

    def period_map(self, T_c: float, delay: int = 0) -> np.ndarray:
        """The sampled loop's one-period map linearised, on [xi; U_{k-1}, ..., U_{k-delay}]."""
        import control as ct

        A_h, B_h, G, C = self.A_h, self.B_h, self.G, self.C
        held = ct.c2d(ct.ss(A_h, B_h, np.eye(len(self.names)), 0), T_c, method="zoh")
        Phi, Gamma = np.asarray(held.A), np.asarray(held.B)
        n, m = Phi.shape[0], Gamma.shape[1]
        if delay == 0:
            return Phi + Gamma @ G + T_c * C
        M = np.zeros((n + m * delay, n + m * delay))
        M[:n, :n] = Phi + T_c * C
        M[:n, n + m * (delay - 1) :] = Gamma  # the voltages computed delay periods ago
        M[n : n + m, :n] = G
        for j in range(1, delay):
            M[n + m * j : n + m * (j + 1), n + m * (j - 1) : n + m * j] = np.eye(m)
        return M

    def spectral_radius(self, T_c: float, delay: int = 0) -> float:
        """The largest |pole| of the sampled loop at T_c with delay periods of delay (< 1: stable)."""
        return float(np.max(np.abs(np.linalg.eigvals(self.period_map(T_c, delay)))))

    def broken_at(self, channel: int) -> Any:
        """The continuous loop broken at voltage `channel` (0: U1, left; 1: U2, right), the other
        closed: python-control's StateSpace of L(s) for negative feedback (closing it gives A)."""
        import control as ct

        other = 1 - channel
        A_cut = self.A_h + self.C + np.outer(self.B_h[:, other], self.G[other])
        return ct.ss(A_cut, self.B_h[:, [channel]], -self.G[[channel]], 0)

    def channel_margins(self) -> list[dict[str, float]]:
        """Loop-at-a-time margins of the continuous loop (python-control's stability_margins), one
        voltage's loop broken and the other closed: the gain margin (a factor on |L| at the phase
        crossover; below 1, a reduction), the phase margin (deg) at the gain crossover (rad/s), and
        the delay margin pm / w_gc (s) that one voltage tolerates before the loop turns unstable."""
        import warnings

        import control as ct

        out = []
        for k in (0, 1):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # python-control warns of the integrators' poles at 0
                gm, pm, _, _, wgc, _ = ct.stability_margins(self.broken_at(k))
            delay = math.radians(pm) / wgc if np.isfinite(pm) and np.isfinite(wgc) and wgc > 0 else math.inf
            out.append({"gain_margin": float(gm), "phase_margin": float(pm), "crossover": float(wgc),
                        "delay_margin": float(delay)})  # fmt: skip
        return out

    def period_bound(self, delay: int = 0) -> float:
        """The period at which the spectral radius first reaches 1 (s): every shorter period on the
        scan is locally stable; inf if none up to the scan's end (2 s), 0 if it is above 1 already
        at its start (0.1 ms: the continuous loop itself unstable, or a mode faster than that)."""
        from scipy.optimize import brentq

        below = None
        for T in BOUND_GRID:
            if self.spectral_radius(T, delay) >= 1.0:
                if below is None:
                    return 0.0
                return float(brentq(lambda s: self.spectral_radius(s, delay) - 1.0, below, T, xtol=1e-9, rtol=1e-9))
            below = T
        return math.inf

    def delay_margin(self, T_c: float) -> int | None:
        """The most whole periods of delay the loop tolerates at T_c (None: unstable without delay)."""
        if self.spectral_radius(T_c, 0) >= 1.0:
            return None
        for d in range(1, DELAY_LIMIT + 1):
            if self.spectral_radius(T_c, d) >= 1.0:
                return d - 1
        return DELAY_LIMIT


def linearise(sc: Scenario, at: str = "start", heading: float | None = None) -> Linearisation:
    """The loop of sc linearised at its equilibrium.

    Args:
        sc: a scenario on a circle or a line (the derived plant, e0 = e0' = 0).
        at: where on the continuum of the higher Taylor coefficients: "start" (their initial
            values, 0) or "settled" (where the continuous run of sc leaves them at T).
        heading: the reference's heading (rad) to linearise at; its start's by default (the world-
            frame Coulomb friction of (70) makes the slope depend on it: bounds_over_headings).

    Returns:
        The Linearisation (its modes, period map, spectral radius, period bound, delay margin).

    Raises:
        ScenarioError: a scenario the linearisation does not describe, one line naming the field.

    Example:
        >>> import wmrsab
        >>> from wmrsab.analysis import linearise
        >>> lin = linearise(wmrsab.paper_scenario())
        >>> round(lin.period_bound() * 1e3, 1)  # ms: the sampled loop is locally stable below it
        73.5
        >>> lin.delay_margin(0.01)  # whole periods of delay it tolerates at 10 ms
        3
    """
    from wmrsab.plan import plan

    applicable(sc)
    if at not in ("start", "settled"):
        raise ScenarioError(f"at: 'start' or 'settled', got {at!r}")
    lin_sc = linear_scenario(sc)
    free_names = model_json()["linearised"]["free"]
    free = np.zeros(len(free_names))
    if at == "settled":
        from wmrsab.simulate import simulate

        r = simulate(lin_sc)
        if r.status != "ok":
            raise ScenarioError(f"at = 'settled': the continuous run did not complete ({r.message})")
        free = np.array([float(r[n][-1]) for n in free_names])
    pl = plan(lin_sc)
    return _evaluate(lin_sc, pl.p, free, float(pl.reference.q0[2]) if heading is None else heading, at)


def _evaluate(lin_sc: Scenario, p: np.ndarray, free: np.ndarray, heading: float, at: str) -> Linearisation:
    """The emitted functions at the equilibrium of (p, the continuum point free, heading), the
    continuum's rows and columns left out."""
    from wmrsab._runtime.generated import load_model

    model = load_model()
    info = model_json()["linearised"]
    names, free_names = tuple(info["state"]), set(info["free"])
    f = _functions(model.root)
    d = np.zeros(len(model.reference_data))
    keep = [i for i, n in enumerate(names) if n not in free_names]
    k = np.ix_(keep, keep)
    xi = np.asarray(f["equilibrium"](p, free, heading), float).ravel()
    A = np.asarray(f["loop"](0.0, xi, p, d, heading)[1], float)
    U = np.asarray(f["sampled"](0.0, xi, p, d, np.zeros(2), heading)[2], float).ravel()
    _, _, _, A_h, B_h, G, C = (np.asarray(v, float) for v in f["sampled"](0.0, xi, p, d, U, heading))
    return Linearisation(
        lin_sc, names, tuple(names[i] for i in keep), xi, A[k], A_h[k], B_h[keep], G[:, keep], C[k], at=at,
        heading=heading, p=p,
    )  # fmt: skip


def period_bound(sc: Scenario, delay: int = 0) -> float:
    """The largest control period (s) at which sc's sampled loop is locally stable with delay whole
    periods of delay: linearise(sc).period_bound(delay)."""
    return linearise(sc).period_bound(delay)


def delay_margin(sc: Scenario) -> int | None:
    """The whole periods of delay sc's loop tolerates at its own control period (None: unstable
    without delay). Raises ScenarioError for a continuous controller (period 0)."""
    if sc.controller.period <= 0:
        raise ScenarioError("controller.period: a delay margin is in periods of a sampled controller; got 0")
    return linearise(sc).delay_margin(sc.controller.period)


def bounds_over_headings(lin: Linearisation, n: int = HEADINGS) -> tuple[float, float]:
    """(smallest, largest) period bound of lin's loop over n headings of the reference, at lin's
    point of the Taylor continuum: the friction (70) acts in the world frame, so on a circle the
    slope of the loop turns with the heading (a little)."""
    turned = (lin.turned_to(lin.heading + 2 * math.pi * (j + 0.1) / n) for j in range(n))
    bounds = [t.period_bound() for t in turned]
    return min(bounds), max(bounds)


def settled_plan(
    lin: Linearisation,
    offset: tuple[float, float, float] = (0.01, 0.0, 0.01),
    period: float = 0.0,
    deviation: dict[str, float] | None = None,
) -> Any:
    """A RunPlan of lin's scenario started at its equilibrium, the robot offset from q_ref(0) by
    (dx, dy, dtheta) (m, m, rad) and any other error-loop state moved by deviation: the speeds,
    currents and Taylor coefficients already settled, so that the run stays where the linearisation
    holds. period > 0: the sampled controller's."""
    from dataclasses import replace

    from wmrsab.plan import plan

    sc = lin.scenario if period == 0 else with_changes(lin.scenario, {"controller": {"period": period}})
    pl = plan(sc)
    x = pl.x0_by_name
    eq = {n: v + (deviation or {}).get(n, 0.0) for n, v in lin.equilibrium.items()}
    q_ref0 = (x["x_ref"], x["y_ref"], x["theta_ref"])
    x["x"], x["y"], x["theta"] = (r + o for r, o in zip(q_ref0, offset))
    x.update({n: eq[n] for n in eq if n in x})
    x["h1"], x["h_d1"], x["h_d2"] = 0.0, eq["e1"], x["theta"] + eq["e2"]  # e = h_d - [h1, theta]
    return replace(pl, x0=np.array([x[n] for n in pl.model.state], float))
