"""The report's section "Gains within the actuator limit": a tune on the six starts of (76) with
U_max = 40 V and saturation on, the drive's current limit on (within traction), beside Table 3's gains (examples/tune-actuator-limit.toml is the
same spec as a file; a test keeps the two equal)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab.errors import ScenarioError
from wmrsab.result import INDEX_NAMES
from wmrsab.scenario import PAPER_STARTS_76
from wmrsab.tune.output import case_cells

GAINS = {  # bounds: a decade or more around Table 3 and the start below on each side
    "gains.k1": (0.05, 5.0),
    "gains.k2": (0.05, 5.0),
    "gains.k3": (0.1, 300.0),
    "gains.gamma": (0.01, 5000.0),
    "gains.rho": (0.001, 1.0),
    "gains.ka": (0.01, 2.0),
    "gains.kb": (0.05, 50.0),
    "gains.kc": (0.05, 50.0),
}
# where CMA-ES starts: Table 3's gains diverge under the current limit from four of the six starts
# (its gamma = 500 winds up). These meet this spec's constraints: the best of a 300-trial tune of
# this spec (then 60 polish evaluations) from the best of a nominal 300-trial tune with I_max =
# 1.5 A (k1 .0743, k2 2.55, k3 47.2, gamma .0103, rho .00265, ka .0324, kb 1.03, kc 1.41), rounded;
# from that start CMA-ES's penalty led it to gains that never settle (docs/modelling.md)
START = {"k1": 0.109, "k2": 4.37, "k3": 31.5, "gamma": 0.0852, "rho": 0.0119, "ka": 0.0368, "kb": 0.666, "kc": 0.984}
# the drive's current limit: the parameter table's I_max (1.5 A, 0.82 of the 1.8 A a wheel holds at
# rest on mu = 1). No fixed limit serves the whole +-20 % band: the strongest motor on the lightest
# robot slips at rest above 1.2 A, and for the weakest (K_m -20 %) 600 trials found no gains at 1.2 A
# (docs/modelling.md); hence the chance form below
I_MAX = 1.5
# the plant parameters a robot's data sheet gets wrong: +-20 % each
UNCERTAIN = ("robot.m_c", "robot.I_w", "robot.f_v", "robot.f_c", "motor.R_m", "motor.K_b", "motor.K_m",
             "motor.J_m", "motor.B_m")  # fmt: skip
SPEC: dict[str, Any] = {
    "base": {"simulation": {"saturation": True, "current_limit": True}, "motor": {"I_max": I_MAX}, "gains": START},
    "cases": {
        "starts": "paper-76",
        # the nominal plant and four draws of a Latin hypercube: four iid draws (seed 1) held no motor
        # weaker than K_m -2 %, so the tuned gains failed on half of the fresh draws, all weak ones
        "uncertainty": {
            "samples": 4,
            "seed": 1,
            "design": "lhs",
            "nominal": True,
            "fields": {f: {"percent": 20} for f in UNCERTAIN},
        },
    },
    "search": {k: {"low": lo, "high": hi, "log": True} for k, (lo, hi) in GAINS.items()},
    "objective": {"minimize": ["e1"], "aggregate": "mean"},
    # a chance form: every constraint on every case of the nominal plant and of 3 of the 4 draws
    "constraints": {
        "peak_abs_U": "U_max",
        "margin": 1.0,
        "mu_required": "mu",
        "diverged": False,
        "settled_by": 100.0,
        "on_draws": 0.75,
    },
    "tune": {"trials": 300, "batch": 10, "seed": 0, "polish": 60, "period": 0.001},
}


def spec(variant: str = "derived"):
    from wmrsab.tune import from_dict

    data = {**SPEC, "base": {**SPEC["base"], "simulation": {**SPEC["base"]["simulation"], "variant": variant}}}
    return from_dict(data, "the report's tune (examples/tune-actuator-limit.toml)")


def _row(start: str, gains: str, case: dict[str, Any]) -> str:
    return "| " + " | ".join([start, gains, *case_cells(case)]) + " |"


def section(out: Path, paper_starts: dict[str, Any], variant: str = "derived", trials: int | None = None) -> str:
    """Run (or resume) the tune into out/ and return the markdown section. paper_starts: the
    report's Results of the six starts with Table 3's gains and saturation off (as the paper).
    trials: fewer than the spec's (and a polish of at most a quarter of them)."""
    from dataclasses import replace

    from wmrsab.sweep.run import row_of
    from wmrsab.tune import NoFeasibleCandidate, run

    tuned_spec = spec(variant)
    if trials is not None:
        if trials < 1:
            raise ScenarioError(f"--tune-trials must be >= 1, got {trials}")
        tuned_spec = replace(tuned_spec, trials=trials, polish=min(tuned_spec.polish, trials // 4))
    refused = ""
    try:
        outcome = run(tuned_spec, out)
        best = outcome.best
    except NoFeasibleCandidate as exc:
        outcome = exc.outcome
        # the best that held on the analytic plant, refused by the MuJoCo verification: shown, flagged
        best = next((c for c in (outcome.checks if outcome else []) if c.mujoco is not None), None)
        if best is None:
            return f"## Gains within the actuator limit\n\nThe tune found no candidate to report: {exc}.\n"
        refused = (
            f"**Refused by the verification on the MuJoCo plant** ({best.reason}): no `best.toml` is written "
            f"(`wmrsab tune` exits 6: {exc}). The candidate below held every constraint on the analytic plant, "
            "refined too; its figures show where a robot leaves the no-slip model.\n"
        )
    assert best is not None and best.params is not None
    u_max = tuned_spec.base.motor.U_max
    limits = "limits on" if tuned_spec.base.simulation.current_limit else "saturation on"
    nominal = nominal_spec(tuned_spec)  # the six starts on the nominal plant, whatever the tune's cases
    tuned = _rows(nominal, best.params)
    base_rows = _rows(nominal, table3(tuned_spec))
    paper = [row_of(0, r) for r in paper_starts.values()]
    head = (
        "| start | gains | "
        + " | ".join(INDEX_NAMES)
        + " | peak abs U (V) | peak mu_required | settling (s) | status |"
    )
    lines = [head, "|" + "---|" * 10]
    for j, q in enumerate(PAPER_STARTS_76):
        label = "[" + ", ".join(f"{v:.3g}" for v in q) + "]"
        lines.append(_row(label, f"tuned, {limits}", tuned[j]))
        lines.append(_row("", f"Table 3, {limits}", base_rows[j]))
        lines.append(_row("", "Table 3, saturation off (paper)", paper[j]))
    both = [k for k, p in enumerate(paper) if p["status"] == "ok" and tuned[k]["status"] == "ok"]
    e1_ratio = np.mean([tuned[k]["e1"] / paper[k]["e1"] for k in both]) if both else math.nan
    settle_t = np.mean([tuned[k]["settling_time"] for k in both]) if both else math.nan
    settle_p = np.nanmean([paper[k]["settling_time"] for k in both]) if both else math.nan
    peak_p = max(p["peak_abs_U"] for p in paper)
    diverged_clipped = sum(c["status"] != "ok" for c in base_rows)
    params = ", ".join(f"{k.split('.')[1]} = {v:.4g}" for k, v in best.params.items())
    text = [
        "## Gains within the actuator limit\n",
        (
            f"Table 3's gains ask for up to {peak_p:.3g} V from the {u_max:g} V drive of Table 2 on the six starts "
            f"of (76); with the drive's limits on ({_limit_words(tuned_spec)}), {diverged_clipped} of the six diverge. `wmrsab tune` searched the eight "
            f"gains ({outcome.spec.trials} trials, {outcome.spec.sampler}, seed {outcome.spec.seed}"
            f"{f', then a {outcome.spec.polish}-evaluation Nelder-Mead polish' if outcome.spec.polish else ''}; bounds "
            f"in `tune/tune.md`) for the lowest mean e1 over {_case_words(outcome.spec)} with the default "
            f"disturbance and the drive's limits on, subject to: {_constraint_words(outcome.spec)}. "
            f"Best ({'trial ' + str(best.number) if best.number >= 0 else 'the polish'}): {params}.\n"
        ),
        refused,
        "\n".join(lines) + "\n",
        (
            f"The rows are the six starts on the nominal plant (the tune's own cases are in `tune/tune.md`; its "
            f"verification one refinement finer moved the objective {max(best.change):.2%}). "
            f"{sum(math.isfinite(c['settling_time']) for c in tuned)} of the six settle, "
            f"{sum(c['status'] != 'ok' for c in tuned)} diverge, and the peak demand (at every step) is "
            f"{max(c['peak_abs_U'] for c in tuned):.4g} V.\n"
        ),
        _survival_text(nominal, best.params, u_max, tuned),
        f"**What the drive's limits cost**: on the {len(both)} starts where Table 3's gains (unclipped, as in the "
        f"paper) complete, the tuned e1 is on average {e1_ratio:.3g} times theirs, and the robot settles after "
        f"{settle_t:.3g} s instead of {settle_p:.3g} s (means over those starts); e2, e3 and e4 are "
        + ", ".join(f"{_mean_ratio(tuned, paper, both, k):.3g}" for k in ("e2", "e3", "e4"))
        + " times theirs.\n",
        _random_text(outcome),
        "![tuned paths](tune/cases_paths.png)\n![tuned voltages](tune/cases_voltages.png)\n![history](tune/history.png)\n",
        _sampled_line(outcome.spec, best),
        "On the MuJoCo plant (`tune/tune.md`): " + _mujoco_line(outcome.mujoco) + "\n",
    ]
    return "\n".join(text)


def _sampled_line(spec, best) -> str:
    if spec.period <= 0 or best.sampled is None:
        return ""
    moved = ", ".join(f"{c:+.2%}" for c in best.sampled_change)
    return (
        f"The verification ran every case with the controller sampled at {1000 * spec.period:g} ms too "
        f"(`tune/tune.md`): {best.sampled.status}, mean e1 {moved} against the continuous law.\n"
    )


def _limit_words(spec) -> str:
    sim, mot = spec.base.simulation, spec.base.motor
    words = [f"U clipped at {mot.U_max:g} V"] if sim.saturation else []
    words += [f"the current at {mot.I_max:g} A"] if sim.current_limit else []
    return " and ".join(words) or "none"


def table3(spec) -> dict[str, float]:
    """Table 3's value of every searched field (the parameter table's defaults; one per channel)."""
    from wmrsab.validation import default_of, entry

    out = {}
    for s in spec.search:
        value = default_of(entry(*s.name.split(".")))
        out[s.name] = float(value[0] if isinstance(value, tuple) else value)
    return out


def nominal_spec(tuned_spec):
    """The tune's spec with the six starts on the nominal plant as its cases."""
    from dataclasses import replace

    from wmrsab.scenario import with_changes
    from wmrsab.tune.spec import Case

    cases = tuple(Case(f"q0 {list(q)}", with_changes(tuned_spec.base, {"initial": {"q": q}})) for q in PAPER_STARTS_76)
    return replace(tuned_spec, cases=cases)


def _rows(spec, params) -> list[dict[str, Any]]:
    """The sweep row of each case of spec with params (None: the base's gains), in this process."""
    from wmrsab.sweep.run import run_batch
    from wmrsab.tune.study import Candidate, case_runs

    return run_batch(case_runs(spec, [Candidate(0, params)]))


SURVIVAL_DRAWS, SURVIVAL_SEED = 20, 2026  # fresh draws: not the tune's own (its seed is the spec's)


def survival(spec, params, u_max: float, workers: int | None = None) -> dict[str, Any]:
    """The tuned gains where a robot runs them: the six starts at a 1 kHz controller, on the MuJoCo
    plant, and on SURVIVAL_DRAWS seeded +-20 % draws of every plant parameter (each draw counted
    when all six starts settle by T within u_max)."""
    import os

    from wmrsab.scenario import with_changes
    from wmrsab.sweep.spec import apply, seeded_draws
    from wmrsab.tune.study import Candidate, evaluate
    from wmrsab.tune.verify import mujoco_available

    workers = workers or os.cpu_count() or 1
    at_1khz = _rows(spec.with_cases(lambda sc: with_changes(sc, {"controller": {"period": 0.001}})), params)
    mj = None
    if mujoco_available():
        mj = next(v for _, v in evaluate(spec, [Candidate(0, params)], workers, None, mujoco=True))
    fields = {f: {"percent": 20} for f in UNCERTAIN}
    draws = seeded_draws("survival", fields, SURVIVAL_DRAWS, SURVIVAL_SEED, spec.base, ("robot", "motor"))
    held = gripped = 0
    for draw in draws:
        drawn = spec.with_cases(lambda sc, draw=draw: apply(sc, draw, "survival"))
        rows = _rows(drawn, params)
        held += all(r["status"] == "ok" and math.isfinite(r["settling_time"]) and r["peak_abs_U"] <= u_max
                    for r in rows)  # fmt: skip
        gripped += all(r["peak_mu_required"] <= spec.base.ground.mu for r in rows)
    return {"at_1khz": at_1khz, "mujoco": mj, "draws_held": held, "draws_within_mu": gripped}


def _survival_text(spec, params, u_max: float, nominal_rows: list[dict[str, Any]]) -> str:
    """survival() in words; nominal_rows: the analytic rows of spec's cases with params (computed)."""
    s = survival(spec, params, u_max)
    kilo = s["at_1khz"]
    mj = s["mujoco"]
    settle = "all settle" if all(r["status"] == "ok" for r in kilo) else "do not all complete"
    lines = [
        (
            f"Where a robot runs them: at a 1 kHz controller the six starts {settle}, peak demand "
            f"{max(r['peak_abs_U'] for r in kilo):.4g} V; on {SURVIVAL_DRAWS} fresh seeded draws of every plant "
            f"parameter within +-20 % (seed {SURVIVAL_SEED}: not the tune's), {s['draws_held']} keep all six "
            f"starts settled within {u_max:g} V, and {s['draws_within_mu']} keep all six within the ground's mu "
            f"(peak mu_required at 1 kHz {max(r['peak_mu_required'] for r in kilo):.3g})."
        )
    ]
    if mj is None:
        lines.append('The MuJoCo plant was not available (pip install "wmrsab[mujoco]").')
    else:
        ok = sum(c["status"] == "ok" for c in mj.cases)
        off = [abs(m["e1"] / a["e1"] - 1) for m, a in zip(mj.cases, nominal_rows) if m["status"] == "ok"]
        lines.append(
            f"On the MuJoCo plant {ok} of the six complete"
            + (f", e1 within {max(off):.1%} of the analytic plant's" if off else "")
            + f", peak demand {max(c['peak_abs_U'] for c in mj.cases if c['status'] == 'ok'):.4g} V"
            if ok
            else "On the MuJoCo plant none of the six completes"
        )
    return " ".join(lines) + "\n"


def _case_words(spec) -> str:
    n = len(spec.cases)
    draws = len(spec.plant_draws())
    nominal = any(c.draw is None for c in spec.cases)
    if not draws:
        return "the six starts" if n == 6 else f"{n} cases"
    return f"{n} cases (the six starts on {'the nominal plant and ' if nominal else ''}{draws} seeded plant draws)"


def _constraint_words(spec) -> str:
    con = spec.constraints
    out = ["settled by T" if con.settled_by == spec.base.simulation.T else f"settled by {con.settled_by:g} s"]
    if not con.diverged:
        out.append("none diverged")
    if con.peak_abs_U is not None:
        limit = spec.base.motor.U_max if con.peak_abs_U == "U_max" else con.peak_abs_U
        out.append(f"peak demanded |U| (at every step) <= {limit - con.margin:g} V")
    if con.mu_required is not None:
        out.append("mu_required <= the ground's mu")
    if con.time_above_mu is not None:
        out.append(f"at most {con.time_above_mu:g} s needing more friction than the ground's mu")
    draws = len(spec.plant_draws())
    if con.on_draws < 1 and draws:
        return (
            ", ".join(out) + f" (on the nominal plant and on {spec.draws_kept()} of the {draws} draws: a chance form)"
        )
    return ", ".join(out)


def _mean_ratio(tuned, paper, both, key) -> float:
    return float(np.mean([tuned[k][key] / paper[k][key] for k in both])) if both else math.nan


def _random_text(outcome) -> str:
    f = outcome.frame
    rnd = f[f["study"] == "random"]
    tpe = f[f["study"] == "tuner"]
    if not len(rnd):
        return ""
    n_ok = int((rnd["status"] == "ok").sum())
    best = outcome.random_best
    rnd_best = f"best {best:.4g}" if math.isfinite(best) else "none"
    return (
        f"Random search with the same budget found {n_ok} feasible candidates of {len(rnd)} ({rnd_best}); "
        f"the tuner {int((tpe['status'] == 'ok').sum())}"
        + (f" (best verified {outcome.best.objectives[0]:.4g}).\n" if outcome.best else ".\n")
    )


def _mujoco_line(text: str) -> str:
    """The verification's sentence on the MuJoCo plant (its first line)."""
    return text.strip().splitlines()[0] if text.strip() else "see tune/tune.md"
