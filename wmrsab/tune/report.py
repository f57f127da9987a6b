"""tune.md, best.toml and the figures of a finished tune."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from wmrsab.tune import output, plots, views
from wmrsab.tune.judge import objective_names, objective_words, violation_scale
from wmrsab.tune.verify import TOLERANCE, pareto


def _search_table(spec) -> str:
    lines = ["| field | low | high | scale | base value |", "|---|---|---|---|---|"]
    base = spec.base_params()
    for s in spec.search:
        kind = ("log" if s.log else "linear") + (", integer" if s.integer else "")
        lines.append(f"| `{s.name}` | {s.low:g} | {s.high:g} | {kind} | {base[s.name]:g} |")
    return "\n".join(lines)


def _setting_text(spec) -> str:
    con = spec.constraints
    parts = []
    if con.peak_abs_U is not None:
        limit = "U_max of each case" if con.peak_abs_U == "U_max" else f"{con.peak_abs_U:g} V"
        less = f" less {con.margin:g} V" if con.margin else ""
        parts.append(f"peak demanded |U| (at every integrator step) <= {limit}{less}")
    if con.mu_required is not None:
        limit = "the ground's mu of each case" if con.mu_required == "mu" else f"{con.mu_required:g}"
        parts.append(f"mu_required (the traction rolling without slip needs) <= {limit}")
    if con.time_above_mu is not None:
        parts.append(f"at most {con.time_above_mu:g} s needing more traction than the ground's mu")
    if not con.diverged:
        parts.append("no case diverges")
    if con.settled_by is not None:
        parts.append(f"every case settled (5 cm / 0.05 rad for good) by t = {con.settled_by:g} s")
    if con.period_margin is not None:
        parts.append(
            f"the linearised sampled loop's period bound at least {con.period_margin:g} times the control period "
            f"({spec.margin_period() * 1e3:g} ms unless a case has its own)"
        )
    if con.delay_margin is not None:
        parts.append(f"a delay margin of at least {con.delay_margin} whole periods at that period")
    if con.on_draws < 1:
        parts.append(
            f"these on every case of the base plant and of at least {spec.draws_kept()} of the "
            f"{len(spec.plant_draws())} plant draws "
            f"(on_draws = {con.on_draws:g}: the draws that meet them worst are left out, objective included)"
        )
    sat = {c.scenario.simulation.saturation for c in spec.cases}
    how = {True: "with saturation on", False: "with saturation off"}
    agg = spec.aggregate + (
        f" (level {spec.level:g}: the worst {1 - spec.level:.0%} of cases)" if spec.aggregate == "cvar" else ""
    )
    return (
        f"Minimise {' and '.join(spec.minimize)}, aggregated over the {len(spec.cases)} cases by {agg}, subject to "
        f"{'; '.join(parts) or 'no constraint'}; runs judged {' and '.join(how[s] for s in sorted(sat))}. "
        f"{spec.trials} trials in batches of {spec.batch}, sampler {spec.sampler}, seed {spec.seed}"
        + (f", then a {spec.polish}-evaluation Nelder-Mead polish." if spec.polish else ".")
    )


def _polish_line(outcome) -> str:
    """The polish's outcome when it left no row in the table (it found no better feasible point)."""
    if not outcome.spec.polish or any(c.number < 0 for c in outcome.checks):
        return ""
    return (
        f"The {outcome.spec.polish}-evaluation polish found no better feasible point than trial "
        f"{outcome.best.number}: nothing further to verify.\n"
    )


def _check_table(outcome) -> str:
    names = [objective_words(n) for n in objective_names(outcome.spec)]
    head = ["trial", *names, *(f"refined {n}" for n in names), "largest change", "refined status"]
    if outcome.spec.period > 0:
        head += [*(f"sampled {n}" for n in names), "sampled status"]
    head += [*(f"MuJoCo {n}" for n in names), "MuJoCo status", "verdict"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in outcome.checks:
        cells = [
            str(c.number) if c.number >= 0 else "polish",
            *(output.cell(v) for v in c.objectives),
            *(output.cell(v) for v in c.refined.objectives),
        ]
        cells += [f"{max(c.change):.2%}", c.refined.status]
        if outcome.spec.period > 0:
            sv = c.sampled
            cells += [
                *(output.cell(v) for v in (sv.objectives if sv else [None] * len(names))),
                sv.status if sv else "not run",
            ]
        mj = c.mujoco
        cells += [
            *(output.cell(v) for v in (mj.objectives if mj else [None] * len(names))),
            mj.status if mj else "not run",
        ]
        cells.append(c.reason)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _results(spec, params) -> list[Any]:
    from wmrsab.simulate import simulate

    return [simulate(c.scenario if params is None else spec.candidate(params, c.scenario)) for c in spec.cases]


def sampled_label(spec) -> str:
    return f"tuned, sampled at {1000 * spec.period:g} ms"


def _sampled(spec, best) -> str:
    """What the verification found with the controller sampled at [tune] period, in words."""
    from wmrsab.tune.verify import SAMPLED_TOLERANCE

    if spec.period <= 0 or best.sampled is None:
        return ""
    moved = ", ".join(f"{n} {c:+.1%}" for n, c in zip(objective_names(spec), best.sampled_change))
    return (
        f"The best candidate ran on every case with the controller sampled at {1000 * spec.period:g} ms "
        f"(derive/sampled.py: forward Euler, U held over the period): {best.sampled.status}; objective against "
        f"the continuous law {moved} (refused above {SAMPLED_TOLERANCE:.0%}). Its cases are the "
        f"'{sampled_label(spec)}' rows of the table above.\n"
    )


def _mujoco(spec, best) -> str:
    """What the verification found on the MuJoCo plant (every case), in words."""
    from wmrsab.tune.verify import MUJOCO_TOLERANCE, mujoco_available

    if not spec.mujoco:
        return "Not run ([tune] mujoco = false).\n"
    if not mujoco_available() or best.mujoco is None:
        return 'Not run: the MuJoCo plant needs the mujoco package (pip install "wmrsab[mujoco]").\n'
    names = objective_names(spec)
    moved = ", ".join(f"{n} {c:+.1%}" for n, c in zip(names, best.mujoco_change))
    return (
        f"The best candidate ran on every case on the MuJoCo plant (controller sampled at its 2 ms period, the "
        f"3D model's wheel contacts, which slip where the ground's mu cannot hold them): {best.mujoco.status}; "
        f"objective against the analytic plant {moved} (refused above {MUJOCO_TOLERANCE:.0%}). "
        "Its cases are the 'tuned, MuJoCo' rows of the table above.\n"
    )


def _front(outcome) -> list[int]:
    f = outcome.frame
    t = f[(f["study"] == "tuner") & (f["status"] == "ok")]
    names = objective_names(outcome.spec)
    return pareto([(int(r["trial"]), tuple(r[n] for n in names)) for _, r in t.iterrows()])


def figures(outcome, out: Path, best_runs=None, base_runs=None) -> list[Path]:
    spec, frame = outcome.spec, outcome.frame
    names = objective_names(spec)
    base_obj = outcome.base.objectives
    label = f"{outcome.base_label} gains ({outcome.base.status})"
    files = [plots.history(frame, names[0], base_obj[0], label, out / "history.png", spec.sampler, excess(spec, frame))]
    if len(names) == 2:
        limit = None  # a limit line only where the spec has one
        if spec.constraints.peak_abs_U == "U_max":
            limit = spec.base.motor.U_max
        elif spec.constraints.peak_abs_U is not None:
            limit = float(spec.constraints.peak_abs_U)
        files.append(
            plots.pareto(frame, (names[0], names[1]), _front(outcome), base_obj, label, limit, out / "pareto.png")
        )
    if best_runs is not None:
        files += plots.cases(spec, best_runs, base_runs, ("tuned", outcome.base_label), out)
    drawn, outcome.views = views.draw(spec, frame, out)
    return files + drawn


def excess(spec, frame):
    """Each trial's violations summed, each relative to its limit (0: feasible; NaN: none recorded)."""
    cols = [c for c in frame if c.startswith("violation_")]
    if not cols:
        return frame["trial"] * float("nan")
    total = 0.0
    for c in cols:
        total = total + frame[c].clip(lower=0) / violation_scale(spec, c[len("violation_") :])
    return total


def _least_violating(spec, frame, n: int = 5) -> str:
    """The n trials nearest to feasible: each constraint's excess in its unit, and the total."""
    tuner = frame[frame["study"] == "tuner"].assign(total=excess(spec, frame))
    tuner = tuner[tuner["total"].notna()].sort_values(["total", "trial"]).head(n)
    if not len(tuner):
        return ""
    cols = [c for c in frame if c.startswith("violation_")]
    head = ["trial", *(output.excess_head(c[len("violation_") :]) for c in cols), "total (relative)", "status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in tuner.iterrows():
        cells = [
            str(int(r["trial"])),
            *(output.violation_cell(r[c]) for c in cols),
            f"{r['total']:.3g}",
            str(r["status"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return (
        f"The {len(tuner)} least-violating trials (an excess > 0 breaks its constraint by that much, in its unit; "
        "the total sums them relative to their limits):\n\n" + "\n".join(lines) + "\n"
    )


def _comparison_text(outcome) -> str:
    if not math.isfinite(outcome.random_best) and outcome.spec.baseline:
        return "Random search with the same budget found no feasible trial.\n"
    if not outcome.spec.baseline or outcome.spec.sampler == "random":
        return ""
    best = outcome.best.objectives[0] if outcome.best else math.nan
    return (
        f"Random search over the same space with the same budget ({outcome.spec.trials} trials): best feasible "
        f"{objective_names(outcome.spec)[0]} {outcome.random_best:.4g}, against {best:.4g} for the tuner's verified "
        f"best (ratio {outcome.random_best / best:.3g}; one seed, see `nox -s bench-tune` for three).\n"
    )


def _dropped_text(spec, best) -> str:
    """Under a chance form, the plant draws the tuned gains are not judged on, in each run."""
    if spec.constraints.on_draws >= 1:
        return ""
    runs = {"the refined re-run": best.refined, "the sampled controller": best.sampled, "MuJoCo": best.mujoco}
    said = [
        f"{name}: {', '.join(f'draw {d}' for d in v.dropped) or 'none'}" for name, v in runs.items() if v is not None
    ]
    return (
        f"Left out under on_draws = {spec.constraints.on_draws:g} (their rows are in the table below; the "
        f"constraints and the objective hold without them): {'; '.join(said)}.\n"
    )


def write(outcome, out: Path) -> list[Path]:
    spec, best = outcome.spec, outcome.best
    names = objective_names(spec)
    which = f"trial {best.number}" if best.number >= 0 else "the polish (Nelder-Mead from the best trial)"
    header = (
        f"wmrsab tune of {spec.source}: {which}, {', '.join(f'{n} = {v:.6g}' for n, v in zip(names, best.objectives))}\n"
        f"verified one refinement finer with saturation on (objective moved {max(best.change):.2%})"
    )
    files = [output.write(out / "best.toml", output.best_toml(spec, best.params, header))]
    best_runs, base_runs = _results(spec, best.params), _results(spec, None)
    files += figures(outcome, out, best_runs, base_runs)
    outcome.mujoco = _mujoco(spec, best)
    tuner = outcome.frame[outcome.frame["study"] == "tuner"]
    counts = tuner["status"].value_counts().to_dict()
    lines = [
        f"# Tune: {spec.source}\n",
        _setting_text(spec) + "\n",
        "## Searched\n",
        _search_table(spec) + "\n",
        f"## Cases ({len(spec.cases)})\n",
        "\n".join(f"- {c.label}" for c in spec.cases) + "\n",
        "## Result\n",
        f"{len(tuner)} trials: "
        + ", ".join(f"{k} {v}" for k, v in counts.items())
        + f"; {outcome.seconds:.0f} s on {__import__('os').cpu_count()} cores.\n",
        f"Best ({which}), written to `best.toml`:\n",
        "\n".join(f"- `{k}` = {v:.6g}" for k, v in best.params.items()) + "\n",
        output.aggregate_table(spec, {"tuned": best.refined, f"{outcome.base_label}": outcome.base}).replace(
            "| tuned |", "| tuned (refined re-run) |"
        )
        + "\n",
        _comparison_text(outcome),
        _dropped_text(spec, best),
        "### Every case: tuned beside " + outcome.base_label + "\n",
        output.case_table(
            spec,
            {
                "tuned": best.refined,
                **({sampled_label(spec): best.sampled} if best.sampled else {}),
                **({"tuned, MuJoCo": best.mujoco} if best.mujoco else {}),
                outcome.base_label: outcome.base,
            },
        )
        + "\n",
        (
            f"(The tuned rows are the refined re-run with saturation on; the {outcome.base_label} rows the spec's "
            "own settings; every peak is the largest at any integrator step or controller update.)\n"
        ),
        (
            "![paths](cases_paths.png)\n\n![voltages](cases_voltages.png)\n\n![traction](cases_traction.png)\n\n"
            "![history](history.png)\n"
        ),
    ]
    if len(names) == 2:
        lines.append("![pareto](pareto.png)\n")
    lines.append(outcome.views + "".join(f"\n![{f.stem}]({f.name})\n" for f in files if f.name in views.VIEWS))
    lines += [
        "## Verification\n",
        (
            "Each reported candidate was re-run with rtol and atol / 10 and h_max / 2 (fixed steps halved) and "
            f"saturation on; one whose objective moved by more than {TOLERANCE:.0%} or which broke a constraint is "
            "flagged and not reported as best.\n"
        ),
        _check_table(outcome) + "\n",
        _polish_line(outcome),
        *(["## With the sampled controller\n", _sampled(spec, best)] if spec.period > 0 else []),
        "## On the MuJoCo plant\n",
        outcome.mujoco,
    ]
    files.append(output.write(out / "tune.md", "\n".join(lines)))
    outcome.files = files
    return files


def write_failure(outcome, out: Path) -> Path:
    spec = outcome.spec
    figures(outcome, out)
    tuner = outcome.frame[outcome.frame["study"] == "tuner"]
    text = [
        f"# Tune: {spec.source}\n",
        _setting_text(spec) + "\n",
        "## No candidate to report\n",
        f"{len(tuner)} trials: " + ", ".join(f"{k} {v}" for k, v in tuner["status"].value_counts().to_dict().items()),
        "",
    ]
    text.append(_least_violating(spec, outcome.frame))
    if outcome.checks:
        text += [
            "Feasible trials that failed the verification (refined re-run, sampled controller, MuJoCo plant):\n",
            _check_table(outcome),
            "",
        ]
    text.append("![history](history.png)\n")
    return output.write(out / "tune.md", "\n".join(text))
