"""`wmrsab reproduce`: every scenario of Section 4 into one folder with report.md."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from wmrsab import figures
from wmrsab._runtime.generated import load_model
from wmrsab.compare.runs import compare
from wmrsab.report import comparison as comparison_report
from wmrsab.report import paper_check, robustness, sampling, sampling_edge, trajectories, tuning
from wmrsab.report.output import index_cell, index_table, write_run
from wmrsab.result import Result, relative_change
from wmrsab.run_folder import run_summary
from wmrsab.scenario import PAPER_STARTS_76, Scenario, undisturbed, with_changes
from wmrsab.simulate import refined, simulate


def _q(q) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in q) + "]"


def _file_name(q) -> str:
    """A start as a file name without spaces or brackets: start_-3_-4_0.7854."""
    return "start_" + "_".join(f"{v:.4g}" for v in q)


def step_halving(sc: Scenario) -> tuple[Result, Result, dict[str, float]]:
    """The same run one refinement finer (see refined): the relative change of each index."""
    half = replace(sc, simulation=refined(sc.simulation))
    a, b = simulate(sc), simulate(half)
    change = relative_change(a.indices, b.indices)
    return a, b, change


def _integrator_text(sim: Any, r: Result) -> str:
    if sim.integrator == "adaptive":
        return (
            f"error-controlled ETDRK4 (h_max = {sim.h_max:g} s, rtol = {sim.rtol:g}, atol = {sim.atol:g}, "
            f"index integrals held to {sim.index_tol:g} of both, armature currents to {sim.current_tol:g} times: "
            f"{r.extra['steps_accepted']} steps, {r.extra['steps_rejected']} rejected, smallest "
            f"{r.extra['h_smallest']:.3g} s)"
        )
    return f"ETDRK4 with h = {sim.h:g} s (h = {sim.h_start:g} s over the first {sim.t_start:g} s)"


def _mujoco_section(out: Path, base: Scenario) -> str:
    from wmrsab.mujoco.sim import MujocoUnavailable

    try:
        from wmrsab.report import mujoco as mujoco_report

        return mujoco_report.section(out, base)
    except MujocoUnavailable as exc:
        return f"## The controller on an independent 3D plant (MuJoCo)\n\nNot run: {exc}.\n"


def _clipped_table(clipped: dict[str, Result], unclipped: dict[str, Result]) -> str:
    lines = [
        "| start | status unclipped | e1 | e4 | status clipped | e1 | e4 | peak \\|U\\| demanded / applied (V) | settles clipped |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, c in clipped.items():
        u = unclipped[name]
        d = c.diagnostics()
        lines.append(
            f"| {name} | {u.status} | {index_cell(u.indices['e1'])} | {index_cell(u.indices['e4'])} | {c.status} | "
            f"{index_cell(c.indices['e1'])} | {index_cell(c.indices['e4'])} | {d['peak_abs_U']:.4g} / "
            f"{d['peak_abs_U_applied']:.4g} | {'yes' if paper_check._settled(c) else 'no'} |"
        )
    return "\n".join(lines)


def _assumption_text(r: Result, out: Path) -> str:
    a = paper_check.approximation_error(r)
    rho = a["rho"][0]
    paper_check.approximation_figure(r, out / "main" / "eps_vs_rho.png")
    return (
        "The proof needs |eps| <= rho (45), eps = H - Theta^T Y for the *ideal* constant Theta. Estimating that "
        "Theta by least squares of the true H (= U - h'') on the regressor Y over the main run gives max |eps| = "
        f"{a['max_abs_eps1_run']:.3g} / {a['max_abs_eps2_run']:.3g} V (channels 1 / 2) over the run and "
        f"{a['max_abs_eps1_second_half']:.3g} / {a['max_abs_eps2_second_half']:.3g} V over its second half, against "
        f"rho = {rho:g}: the worst is {a['worst_eps_over_rho_second_half']:.3g} times rho even after the transient, so "
        f"the assumption of (66) **{'holds' if a['assumption_45_holds'] else 'does not hold'}** along the paper's run. "
        "(|H - Ĥ|, which also contains the estimation error (Theta - Theta_hat)^T Y, is "
        f"{a['max_abs_H_minus_Hhat1_second_half']:.3g} / {a['max_abs_H_minus_Hhat2_second_half']:.3g} V over the "
        "second half; it is not the quantity (45) bounds.)\n\n![eps against rho](main/eps_vs_rho.png)\n"
    )


def _further_figures(out: Path, text: str) -> str:
    """Links to every figure the report wrote that the sections above do not show."""
    rest = sorted(str(p.relative_to(out)) for p in out.rglob("*.png") if str(p.relative_to(out)) not in text)
    if not rest:
        return ""
    lines = [
        "\n## Further figures\n",
        "Every other figure this run wrote (per-run figures of the variants and plants above):\n",
    ]
    lines += [f"- [{name}]({name})" for name in rest]
    return "\n".join(lines) + "\n"


@dataclass
class Runs:
    """Everything `reproduce` computes, before a line of the report is written."""

    out: Path
    base: Any
    variant: str
    main: Result
    main_half: Result
    change: dict[str, float]
    starts: dict[str, Result]
    other: str
    alt: Result
    calm: Result
    comparison: Any
    clipped: dict[str, Result]
    findings: list[dict[str, Any]]
    claims: list[dict[str, str]]
    kinematic: dict[str, Any]
    beyond: str
    robust: str
    within: str
    three_d: str
    sampled: str


def reproduce(out: Path, variant: str = "derived", tune_trials: int | None = None) -> Path:
    """Every scenario of Section 4 run into out/, then report.md written from the runs. tune_trials:
    the report's tune with fewer trials than its spec's 300 (a quicker report; the report says how many)."""
    out.mkdir(parents=True, exist_ok=True)
    runs = _run_all(out, with_changes(Scenario(), {"simulation": {"variant": variant}}), variant, tune_trials)
    sections = [
        _title_section(runs), _paper_section(runs), _main_section(runs), _starts_section(runs),
        _stability_section(runs), runs.within, comparison_report.section(runs.comparison, "compare"), runs.beyond,
        runs.robust, runs.sampled, runs.three_d, _convergence_section(runs), _settings_section(runs),
    ]  # fmt: skip
    text = "\n".join(sections)
    report = out / "report.md"
    report.write_text(text + _further_figures(out, text))
    return report


def _run_all(out: Path, base: Any, variant: str, tune_trials: int | None = None) -> Runs:
    """The runs of the report, phase by phase, with a progress bar (one line per phase on a pipe)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    tasks = 1 + len(PAPER_STARTS_76) + 1 + 1 + 1 + 1 + 1 + 1 + 1 + 1 + 1 + 1
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    ) as bar:
        job = bar.add_task("reproducing Section 4", total=tasks)
        piped = not bar.console.is_terminal

        def phase(what: str) -> None:
            """The bar's description; one line each when the output is not a terminal (no bar then)."""
            bar.update(job, description=what)
            if piped:
                print(f"reproduce: {what}", file=sys.stderr, flush=True)

        phase("main start, step halving")
        main, main_half, change = step_halving(base)
        write_run(main, out / "main")
        bar.advance(job)

        starts: dict[str, Result] = {}
        for q in PAPER_STARTS_76:
            phase(f"start {_q(q)}")
            r = simulate(with_changes(base, {"initial": {"q": q}}))
            starts[_q(q)] = r
            (out / "fig8_runs").mkdir(exist_ok=True)
            (out / "fig8_runs" / f"{_file_name(q)}.json").write_text(json.dumps(run_summary(r), indent=1) + "\n")
            bar.advance(job)
        figures.path_xy(
            list(starts.values()), list(starts), out / "fig8_paths.png", "Tracking from the six starts of (76) (Fig 8)"
        )

        other = "printed" if variant == "derived" else "derived"
        phase(f"{other} plant variant")
        alt = simulate(with_changes(base, {"simulation": {"variant": other}}))
        write_run(alt, out / f"main_{other}")
        bar.advance(job)

        phase("undisturbed run")
        calm = simulate(undisturbed(base))
        bar.advance(job)

        phase("comparisons: ASMDAC, ASGRC")
        comparison = compare(base)
        comparison_report.write(comparison, out / "compare")
        bar.advance(job)

        phase("saturation on: main and six starts")
        clipped = {
            name: simulate(with_changes(base, {"initial": {"q": q}, "simulation": {"saturation": True}}))
            for name, q in [("main " + _q(base.initial.q), base.initial.q)] + [(_q(q), q) for q in PAPER_STARTS_76]
        }
        bar.advance(job)

        phase("the paper's claims: disturbance study")
        study = paper_check.disturbance_study(base)
        findings = paper_check.study_findings(study)
        paper_check.study_figure(study, out / "disturbance_study.png")
        claims = paper_check.claims(base, study, starts)
        kinematic = paper_check.kinematic_asmdac(base)
        bar.advance(job)

        phase("other trajectories: figure-eight, waypoints")
        beyond = trajectories.section(out / "trajectories", base)
        bar.advance(job)

        phase("robustness sweeps")
        robust = robustness.section(out / "robustness", {"simulation": {"variant": variant}})
        bar.advance(job)

        phase("gains within the actuator limit (wmrsab tune)")
        within = tuning.section(out / "tune", starts, variant, trials=tune_trials)
        bar.advance(job)

        phase("MuJoCo plant: four starts")
        three_d = _mujoco_section(out / "mujoco", base)
        bar.advance(job)

        phase("the sampled controller: 0.1 ms to 50 ms")
        sampled = _sampled_section(out / "sampling", base, variant)
        bar.advance(job)
    return Runs(
        out, base, variant, main, main_half, change, starts, other, alt, calm, comparison, clipped, findings, claims,
        kinematic, beyond, robust, within, three_d, sampled,
    )  # fmt: skip


def _sampled_section(out: Path, base: Any, variant: str) -> str:
    study = sampling.study(out, base, {"simulation": {"variant": variant}})
    sampling.figure(study, out / "sampling.png", base.motor.U_max)
    text = sampling.section(study, "sampling", base.motor.U_max)
    if variant != "derived":  # the linearisation is of the derived plant (wmrsab.analysis.applicable)
        return text + "\nThe local period bound is of the derived plant only: not drawn for the printed one.\n\n"
    with_variant = with_changes(base, {"simulation": {"variant": variant}})
    edge = sampling_edge.study(with_variant, sampling.starts_of(with_variant))
    sampling_edge.figure(edge, out / "sampling-edge.png")
    return text + "\n" + sampling_edge.section(edge, "sampling")


def _title_section(r: Runs) -> str:
    sim = r.base.simulation
    kind = "derived from first principles" if r.variant == "derived" else "as printed in (67)-(73)"
    return (
        "# wmrsab: reproduction of Section 4\n\n"
        f"Plant variant: **{r.variant}** (matrices {kind}); "
        f"engine: {r.main.engine}; horizon T = {sim.T:g} s; {_integrator_text(sim, r.main)}; outputs every {sim.sample:g} s. "
        "Wheel 1 = left, 2 = right. All numbers below come from this run of the code.\n"
    )


def _paper_runs(r: Runs) -> dict[str, Any]:
    """The paper's own runs (Table 3's gains, saturation off) by name."""
    return {
        "main " + _q(r.base.initial.q): r.main,
        **{f"start {k}": s for k, s in r.starts.items()},
        "Table 5 proposed": r.comparison.proposed_main,
        "Table 7 proposed": r.comparison.proposed_near,
    }


def _paper_section(r: Runs) -> str:
    """The paper beside the reproduction: Tables 5 and 7, the disturbance study, the claims, actuators, (45)."""
    base, main, starts, comparison = r.base, r.main, r.starts, r.comparison
    t = comparison.tables()
    findings, claims, clipped, out = r.findings, r.claims, r.clipped, r.out
    return (
        "## The paper beside the reproduction\n\n"
        "Every cell of Tables 5 and 7: the value printed in the paper, the value this run of the code gives, and "
        "their ratio (defaults as documented: the disturbance amplitudes of (74)-(75) are 'about a quarter of the "
        "maximum', docs/modelling.md; nothing is tuned toward the printed values).\n\n"
        + paper_check.printed_table(t)
        + "\n\n### Disturbance study\n\n"
        "The text fixes (74)-(75) only as 'about a quarter of the maximum amplitude'. Both table scenarios, all "
        "three controllers, with the default amplitudes a1, b1, a2, b2 scaled by s in {"
        + ", ".join(paper_check._fmt_s(x) for x in paper_check.SCALES)
        + "}. Dashed lines: the printed values.\n\n![disturbance study](disturbance_study.png)\n\n"
        + paper_check.study_text(findings)
        + "\n\n**Finding** (from these runs):\n\n"
        + paper_check.study_summary(findings)
        + "\n\n"
        + paper_check.study_conclusion(findings, r.kinematic)
        + "\n\n### The paper's claims, checked\n\n"
        + paper_check.claims_table(claims)
        + "\n\n### Actuators: what the law asks and what a motor can give\n\n"
        "Peak voltage demanded by (63) and applied, peak armature current, the time the demand spends above "
        f"U_max = {base.motor.U_max:g} V, and the friction coefficient rolling without slip needs (derive/traction.py: "
        "the contact forces of (27) against the normal forces; peak and time above the ground's mu). Every peak is "
        f"the largest at any integrator step, not at the {base.simulation.sample:g} s output samples. Saturation is "
        "off in the paper's runs (U applied as computed).\n\n"
        + paper_check.actuator_rows(_paper_runs(r))
        + "\n\n"
        + paper_check.traction_text(_paper_runs(r), base.ground.mu)
        + "\n\nThe same starts with saturation on (U clipped at ±U_max), beside the unclipped indices:\n\n"
        + _clipped_table(clipped, {"main " + _q(base.initial.q): main, **starts})
        + "\n\n### The assumption behind (66)\n\n"
        + _assumption_text(main, out)
        + "\n"
    )


def _main_section(r: Runs) -> str:
    """The main start (Figs 4-7): disturbed, undisturbed and on the other plant variant."""
    base, main = r.base, r.main
    return (
        "## Main start q(0) = "
        + _q(base.initial.q)
        + " (Figs 4-7)\n\n"
        + index_table(
            {
                "proposed (disturbed, (74)-(75))": main.indices,
                "proposed, no disturbance": r.calm.indices,
                f"proposed on the {r.other} plant": r.alt.indices,
            }
        )
        + f"\n\nStatus: {main.status} ({main.message}).\n\n"
        "![path](main/fig4_path.png)\n![posture error](main/fig5_posture_error.png)\n"
        "![task errors](main/fig6_task_errors.png)\n![voltages](main/fig7_voltages.png)\n"
    )


def _starts_section(r: Runs) -> str:
    """The six starts of (76) (Fig 8)."""
    starts = r.starts
    return (
        "## Six starts of (76) (Fig 8)\n\n"
        + index_table({k: r.indices for k, r in starts.items()})
        + "\n\n![fig 8](fig8_paths.png)\n"
    )


def _stability_section(r: Runs) -> str:
    """Actuator demand and the stability assumption of the main run."""
    base, main = r.base, r.main
    d, sim = main.diagnostics(), base.simulation
    rise_k = d["V_k_first_rise_t"]
    rise_3 = d["V3_track_first_rise_t"]
    return (
        "## Actuator demand and the stability assumption (beyond the paper)\n\n"
        f"- Peak |U| = {d['peak_abs_U']:.4g} V against U_max = {d['U_max']:g} V: "
        f"{'exceeds U_max' if d['exceeds_U_max'] else 'within U_max'} (saturation {'on' if sim.saturation else 'off'}).\n"
        f"- V_k(t) rises at {d['V_k_rises']} of {len(main.t) - 1} samples"
        + (f", first at t = {rise_k:.4g} s" if rise_k is not None else "")
        + "; (26) promises V_k' <= 0 only for the kinematic loop with h' = h_d' exactly, which the "
        "disturbed dynamic loop does not deliver.\n"
        f"- V3 (tracking part) rises at {d['V3_track_rises']} samples"
        + (f", first at t = {rise_3:.4g} s" if rise_3 is not None else "")
        + ". (66) holds only while |eps| <= rho (45), eps = H - Theta^T Y for the ideal constant Theta "
        "(measured in 'The assumption behind (66)' above, and drawn in `main/eps_vs_rho.png`).\n"
        f"- max |H - Ĥ| = {d['max_abs_H_minus_Hhat']:.4g} V over the run and {d['max_abs_H_minus_Hhat_second_half']:.4g} V "
        "over its second half: how far the running estimate Ĥ is from H. This adds the estimation error "
        "(Theta - Theta_hat)^T Y to eps, so it is not the quantity (45) bounds.\n\n"
        "![Lyapunov](main/lyapunov.png)\n![H](main/H_vs_estimate.png)\n"
    )


def _convergence_section(r: Runs) -> str:
    """The main run one refinement finer."""
    main, main_half, change, sim = r.main, r.main_half, r.change, r.base.simulation
    return (
        "## Numerical convergence\n\n"
        + (
            "The main run repeated with the adaptive step's rtol and atol divided by 10 and h_max halved; "
            "relative change of each index:\n\n| index | defaults | refined | relative change |\n|---|---|---|---|\n"
            if sim.integrator == "adaptive"
            else "The main run repeated with both steps halved; relative change of each index:\n\n"
            "| index | h | h/2 | relative change |\n|---|---|---|---|\n"
        )
        + "\n".join(
            f"| {k} | {index_cell(main.indices[k])} | {index_cell(main_half.indices[k])} | {change[k]:.2e} |"
            for k in change
        )
        + "\n"
    )


def _settings_section(r: Runs) -> str:
    """The model in use and the scenario's every setting."""
    base = r.base
    model = load_model()
    return (
        "## Settings\n\n"
        f"Model: generated/ with {len(model.state)} closed-loop states and {len(model.params)} parameters; "
        "see generated/VERIFICATION.md for every checked equation and the misprints found.\n\n"
        "```json\n" + json.dumps(base.to_dict(), indent=1) + "\n```\n"
    )
