"""One result type for every run: the proposed loop on the analytic plant, the comparison
controllers on the torque plant, the controller on the MuJoCo plant."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

INDEX_NAMES = ("e1", "e2", "e3", "e4")
# the outputs whose squares each of (77)-(80) integrates (the driver's trapezoid over the updates)
INDEX_TERMS = {"e1": ("e_p1", "e_p2"), "e2": ("e_p3",), "e3": ("e1", "e2"), "e4": ("edot1", "edot2")}
WRAPPED_E2 = "e2_wrapped"  # (78) with e_p3 wrapped to (-pi, pi], at the output samples


def wrap(angle: np.ndarray) -> np.ndarray:
    """An angle wrapped to (-pi, pi]."""
    return np.angle(np.exp(1j * np.asarray(angle, float)))


def wrapped_e2(t: np.ndarray, e_p3: np.ndarray, T: float) -> float:
    """(78) of the wrapped heading error, by the trapezoidal rule at the output samples. (78) as
    printed integrates e_p3 as the loop integrates it (unwrapped), and the paper's numbers need
    that; a robot that settles a whole turn off then has a large e2 but tracks as well, since the
    law (22) depends on sin(e_p3) only."""
    return float(np.trapezoid(wrap(e_p3) ** 2, t) / T)


def window_indices(r: Any, start: float) -> dict[str, float]:
    """(77)-(80) over [start, T] of a run, as means over that window (the full run's are over
    [0, T]), by the trapezoidal rule at the output samples: the last tenth of a long run says how it
    holds, which the whole run's mean hides under its start."""
    t = np.asarray(r.t, float)
    keep = t >= start - 1e-9 * max(1.0, abs(start))
    if keep.sum() < 2:
        raise ValueError(f"window_indices: fewer than two samples in [{start:g}, {t[-1]:g}] s")
    width = t[keep][-1] - t[keep][0]
    return {
        k: float(np.trapezoid(sum(np.asarray(r[n], float)[keep] ** 2 for n in terms), t[keep]) / width)
        for k, terms in INDEX_TERMS.items()
    }


HEADING_SETTLED = 0.05  # rad: a final heading error this close to a multiple of 2 pi counts as settled there


def turns_off(e_p3: np.ndarray) -> int:
    """The whole turns k by which a run ended settled off the reference heading: e_p3(T) within
    HEADING_SETTLED of 2 pi k, k != 0. 0 when it settled on it, or has not settled at all."""
    last = float(e_p3[-1])
    if not np.isfinite(last):
        return 0
    k = round(last / (2 * np.pi))
    return k if abs(last - 2 * np.pi * k) <= HEADING_SETTLED else 0


class Status(StrEnum):
    """How a run ended. A str: `r.status == "ok"` holds for Status.OK."""

    OK = "ok"
    DIVERGED = "diverged"


def _peak(values: Any) -> float:
    """The largest |value|, NaN when there is none (a run that diverged at its first update)."""
    a = np.abs(np.asarray(values, float))
    a = a[~np.isnan(a)]
    return float(a.max()) if a.size else math.nan


def actuator_summary(t: np.ndarray, demanded: np.ndarray, applied: np.ndarray, current: np.ndarray, U_max: float):
    """What the law asked of the motors against what they can give: peak |U| demanded and applied,
    peak armature current, and the time the demand spent above U_max (at the output samples).
    exceeds_U_max is its own flag: a run's status is only ever 'ok' or 'diverged'."""
    demanded = np.abs(np.asarray(demanded, float))
    dem = np.where(np.isnan(demanded), -np.inf, demanded).max(axis=1) if demanded.size else np.zeros(0)
    above = dem > U_max
    dt = np.diff(t, append=t[-1]) if len(t) > 1 else np.zeros(len(t))
    return {
        "peak_abs_U": _peak(demanded),
        "peak_abs_U_applied": _peak(applied),
        "peak_abs_I": _peak(current),
        "U_max": float(U_max),
        "exceeds_U_max": bool(above.any()),
        "time_above_U_max": float(np.sum(dt[above])),
    }


@dataclass(repr=False)
class Result:
    """One run of any back end (analytic, sampled, MuJoCo, exported controller, comparison
    controller): its named time series at the output samples, its indices (77)-(80) and its status.

    Attributes:
        scenario: the scenario that ran (a `Scenario`; `r.scenario.gains.k3`, ...).
        t: the output sample times, s (every `simulation.sample` from 0 to T; shorter if it diverged).
        columns: every series by name (`generated/model.json`'s outputs and states; their units in
            `columns.json` of a run folder); read one as `r["U1"]`.
        status: `Status.OK`, or `Status.DIVERGED` (its series are kept up to the divergence).
        message: what happened, in one line ("completed", or why it diverged).
        indices: e1-e4 of (77)-(80) over [0, T] and `e2_wrapped`; None where a controller does not
            define one (a diverged run's are None).
        controller: "proposed", "ASMDAC" or "ASGRC".
        plant: which plant, in words: "analytic (derived)", "analytic (printed), controller every
            0.001 s", "MuJoCo", or a comparison controller's torque plant.
        engine: what ran it: the compiled library, CasADi's virtual machine, "mujoco".
        reference: the reference data the run followed (a `ReferenceData`).
        extra: what a back end adds (dense peaks, `chatter_rms`, `loop`, the MuJoCo slip, ...).
        state_names: the integrated states among the columns, in their order.
        plan: the `RunPlan` it ran (parameters, initial state, reference; None for a run loaded from
            a folder).

    Example:
        >>> r = wmrsab.simulate(wmrsab.paper_scenario())
        >>> r.status.name, round(r.indices["e1"], 3)
        ('OK', 1.972)
        >>> r["U1"].shape == r.t.shape
        True
    """

    scenario: Any
    t: np.ndarray
    columns: dict[str, np.ndarray]
    status: Status
    message: str
    indices: dict[str, Any] = field(default_factory=dict)  # e1..e4; None where not defined
    controller: str = "proposed"
    plant: str = "analytic"
    engine: str = ""
    reference: Any = None
    extra: dict[str, Any] = field(default_factory=dict)
    state_names: tuple[str, ...] = ()  # the integrated states among the columns, in their order
    plan: Any = field(default=None, repr=False, compare=False)  # the RunPlan it ran (None: loaded from a folder)

    @property
    def turns_off(self) -> int:
        """Whole turns between the robot's heading and the reference's at the end: nonzero for a robot
        that settled a multiple of 2 pi off (e2 (78) then counts (2 pi k)^2 for it)."""
        return turns_off(self["e_p3"])

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise KeyError(f"no series {name!r} in this {self.controller} run") from None

    @property
    def series_names(self) -> tuple[str, ...]:
        return tuple(self.columns)

    @property
    def q(self) -> np.ndarray:
        return np.c_[self["x"], self["y"], self["theta"]]

    @property
    def q_ref(self) -> np.ndarray:
        return np.c_[self["x_ref"], self["y_ref"], self["theta_ref"]]

    @property
    def states(self) -> np.ndarray:
        """The integrated states, one column each, in the loop's order (model.json)."""
        return np.column_stack([self.columns[n] for n in self.state_names])

    def __repr__(self) -> str:
        idx = ", ".join(f"{k}={'–' if v is None else f'{v:.4g}'}" for k, v in self.indices.items())
        return (
            f"<Result {self.controller} on {self.plant} plant: {self.status}, "
            f"T={self.scenario.simulation.T:g} s, {len(self.t)} samples, {idx}>"
        )

    def to_columns(self) -> dict[str, np.ndarray]:
        return {"t": self.t, **self.columns}

    def to_pandas(self):
        """Every named series as a DataFrame indexed by t."""
        import pandas as pd

        return pd.DataFrame(self.columns, index=pd.Index(self.t, name="t"))

    def actuators(self) -> dict[str, Any]:
        """The law's demand and the applied voltages against U_max, and (where the plant has them)
        the traction the rolling constraint needs against the ground's mu. From every integrator
        step where the run watched them ("peaks_at": "every step"), else from the output samples."""
        sampled = actuator_summary(
            self.t,
            np.c_[self["U1_raw"], self["U2_raw"]],
            np.c_[self["U1"], self["U2"]],
            np.c_[self["i1"], self["i2"]],
            self.scenario.motor.U_max,
        )
        dense = self.extra.get("dense") or {}
        if "peak_abs_U" not in dense:
            return {**sampled, "peaks_at": "output samples"}
        out = {**sampled, **dense, "peaks_at": "every step"}
        out["exceeds_U_max"] = bool(out["time_above_U_max"] > 0 or out["peak_abs_U"] > out["U_max"])
        if "peak_mu_required" in dense:
            out["mu"] = float(self.scenario.ground.mu)
            out["exceeds_mu"] = bool(out["time_above_mu"] > 0 or out["peak_mu_required"] > out["mu"])
        return out

    def diagnostics(self) -> dict[str, Any]:
        """Actuator demand against U_max; for the proposed law also Lyapunov rises and H against Ĥ."""
        out: dict[str, Any] = {}
        if "U1_raw" in self.columns:
            out.update(self.actuators())
        for name in ("V_k", "V3_track"):
            if name in self.columns:
                v = self[name]
                rises = np.flatnonzero(np.diff(v) > 1e-9 * max(1.0, float(np.abs(v).max())))
                out[f"{name}_rises"] = len(rises)
                out[f"{name}_first_rise_t"] = float(self.t[rises[0] + 1]) if len(rises) else None
        if "H_hat1" in self.columns:
            err = np.c_[self["H1"] - self["H_hat1"], self["H2"] - self["H_hat2"]]
            late = self.t >= self.t[-1] / 2
            out["max_abs_H_minus_Hhat"] = float(np.abs(err).max())
            out["max_abs_H_minus_Hhat_second_half"] = float(np.abs(err[late]).max())
            out["rho"] = list(self.scenario.gains.rho)
        return out

    @classmethod
    def load(cls, folder: str | Path) -> Result:
        """A run folder written by `wmrsab simulate` (series.csv, indices.json, scenario.json) read back."""
        from wmrsab.run_folder import read_run

        pieces = read_run(folder)
        return cls(**{**pieces, "status": Status(pieces["status"])})

    def save(self, folder: str | Path) -> list[Path]:
        """Write this run as a run folder (series.csv with columns.json, indices.json, scenario.json;
        folder created), the inverse of `Result.load`; figures are `plot`'s. Returns the files.

            r = wmrsab.simulate(sc)
            r.save("run")
            again = Result.load("run")  # the same series, indices, status and scenario
        """
        from wmrsab.run_folder import write_files

        return write_files(self, Path(folder))

    def plot(self, out: str | Path) -> list[Path]:
        """Draw the paper's figures of this run (Figs 4-7 analogues, and for the proposed law on the
        analytic plant also the Lyapunov functions and H against its estimate) as PNG files into the
        folder `out` (created); returns their paths."""
        from wmrsab import figures

        out = Path(out)
        if "H_hat1" in self.columns or self.engine == "mujoco" or "h1_odo" in self.columns:
            return figures.figures(self, out)  # as `wmrsab simulate` draws them
        return figures.paper_figures(self, out, plant=f"{self.plant} plant")


def relative_change(a: dict, b: dict) -> dict[str, float]:
    """|a - b| / |b| for every index both define (None or 0 in b: left out)."""
    return {k: abs(a[k] - b[k]) / abs(b[k]) for k in a if a[k] is not None and b.get(k) is not None and b[k] != 0}


INDEX_STATES = ("J_e1", "J_e2", "J_e3", "J_e4")  # the running integrals of (77)-(80), times T


def indices_from_states(states: np.ndarray, state_names: tuple[str, ...], T: float) -> dict[str, float]:
    """(77)-(80) from the running integrals J_e1..J_e4 at the end of a run."""
    j = [state_names.index(name) for name in INDEX_STATES]
    return {INDEX_NAMES[k]: float(states[-1, j[k]] / T) for k in range(4)}


def from_arrays(
    scenario: Any,
    t: np.ndarray,
    states: np.ndarray,
    state_names: tuple[str, ...],
    outputs: np.ndarray,
    output_names: tuple[str, ...],
    status: Status,
    message: str,
    **kw: Any,
) -> Result:
    """A Result from the compiled back end's arrays, every column named from model.json."""
    if states.shape[1] != len(state_names) or outputs.shape[1] != len(output_names):
        raise ValueError(
            f"series do not match the names of generated/model.json: {states.shape[1]} states for "
            f"{len(state_names)} names, {outputs.shape[1]} outputs for {len(output_names)} names"
        )
    columns = dict(zip(state_names, states.T))
    for name, values in zip(output_names, outputs.T):
        # an output named like a state (i1, i2) is that state (a gate row of derive/ proves it);
        # a difference would be a wrong model, not something to overwrite silently
        if name in columns and not np.allclose(values, columns[name], rtol=1e-9, atol=1e-12, equal_nan=True):
            raise ValueError(f"the output {name} differs from the state {name}: the generated outputs are wrong")
        columns.setdefault(name, values)
    return Result(scenario, t, columns, status, message, state_names=tuple(state_names), **kw)
