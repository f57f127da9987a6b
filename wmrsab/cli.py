"""The `wmrsab` command: simulate, reproduce, compare, sweep, tune."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import shlex
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from wmrsab.errors import DamagedFile, NamesItsSource, ScenarioError, WmrsabError


def _table(title: str, rows: Mapping[str, Mapping[str, float | None]], diverged: tuple[str, ...] = ()) -> None:
    from rich.console import Console
    from rich.table import Table

    from wmrsab.report.output import index_cell
    from wmrsab.result import INDEX_NAMES, WRAPPED_E2

    tab = Table(title=title)
    tab.add_column("run")
    names = list(INDEX_NAMES)
    if any(WRAPPED_E2 in idx for idx in rows.values()):
        names.insert(2, WRAPPED_E2)  # beside (78): the same integral of the heading error wrapped
    for k in names:
        tab.add_column("e2 wrapped" if k == WRAPPED_E2 else k, justify="right")
    for name, idx in rows.items():
        # a diverged run has no indices: its own mark, not '–' (the paper's "not defined")
        tab.add_row(name, *("diverged" if name in diverged else index_cell(idx.get(k)) for k in names))
    Console().print(tab)


def _say_turns(r) -> None:
    """A warning line for a run that settled whole turns off the reference heading."""
    k = r.turns_off
    if k and r.status == "ok":
        print(
            f"wmrsab: warning: the robot settled {k:+d} turn(s) off the reference heading: e2 (78), which "
            f"integrates e_p3 unwrapped, is {r.indices['e2']:.4g}; wrapped to (-pi, pi] it is "
            f"{r.indices['e2_wrapped']:.4g}",
            file=sys.stderr,
        )


def _scenario(args):
    """The scenario of the command line, its reference and size checked before anything runs."""
    return _planned(args).scenario


def _planned(args):
    """The run the command line asks for, planned once (wmrsab.plan): its scenario from --scenario,
    --ic and --variant, the size and the reference over [0, T] checked (one line naming the file)."""
    from wmrsab.scenario import Scenario, load, with_changes

    sc = load(args.scenario) if args.scenario else Scenario()
    if args.ic:
        sc = with_changes(sc, {"initial": {"q": tuple(args.ic)}}, origin="--ic")
        if math.isfinite(args.ic[2]) and abs(args.ic[2]) > 2 * math.pi:
            import warnings

            warnings.warn(
                f"--ic: theta = {args.ic[2]:g} is more than 2 pi; theta is in radians (degrees? {math.radians(args.ic[2]):.4g} rad)",
                RuntimeWarning,
                stacklevel=2,
            )
    if getattr(args, "variant", None):
        sc = with_changes(sc, {"simulation": {"variant": args.variant}}, origin="--variant")
    return _plan_checked(sc, str(args.scenario) if args.scenario else "default scenario")


def _plan_checked(sc, origin: str):
    """plan(sc), whose checks (the size limits, the reference: v_ref > 0, a readable path) name origin."""
    from wmrsab.errors import ScenarioError
    from wmrsab.plan import plan

    try:
        return plan(sc)
    except ScenarioError as exc:
        raise ScenarioError(f"{origin}: {exc}") from None


def _warn_if_infeasible(pl) -> None:
    """One line when tracking the reference exactly, undisturbed, would already need more than U_max."""
    f = pl.feasibility
    if f["reference_exceeds_U_max"]:
        print(
            f"wmrsab: warning: the reference alone needs up to {f['peak_abs_U_needed']:.3g} V "
            f"(U_max = {f['U_max']:g} V; peak v_ref {f['peak_v_ref']:.3g} m/s, |w_ref| {f['peak_abs_w_ref']:.3g} rad/s)",
            file=sys.stderr,
        )


def _say_actuators(r, label: str = "") -> None:
    """Peak demanded and applied |U| against U_max, and a warning line when the law asks for more."""
    a = r.actuators()
    print(
        f"{label}peak |U| demanded {a['peak_abs_U']:.4g} V, applied {a['peak_abs_U_applied']:.4g} V; "
        f"U_max = {a['U_max']:g} V ({a['peaks_at']})"
    )
    if "peak_mu_required" in a:
        print(f"{label}traction: rolling without slip needs mu up to {a['peak_mu_required']:.3g}; mu = {a['mu']:g}")
        if a["exceeds_mu"]:
            lift = f", a wheel would lift for {a['time_wheel_lift']:.3g} s" if a.get("time_wheel_lift") else ""
            print(
                f"wmrsab: warning: {label}the run leaves the no-slip model (27): it needs more friction than "
                f"ground.mu = {a['mu']:g} for {a['time_above_mu']:.3g} s (peak mu_required "
                f"{a['peak_mu_required']:.3g}{lift}); a real robot slips there",
                file=sys.stderr,
            )
    if a["exceeds_U_max"]:
        how = (
            "clipped to +-U_max"
            if r.scenario.simulation.saturation
            else "applied as asked, as in the paper; simulation.saturation = true clips it"
        )
        print(
            f"wmrsab: warning: {label}the law asks for up to {a['peak_abs_U']:.4g} V, more than U_max = "
            f"{a['U_max']:g} V, for {a['time_above_U_max']:.3g} s of the run ({how})",
            file=sys.stderr,
        )


def _say_reference(pl) -> None:
    """Where a waypoint path starts and how far it cuts the polygon's corners."""
    sc, ref = pl.scenario, pl.reference
    if ref.shape == "waypoints":
        x, y, th = ref.q0
        print(
            f"reference: waypoint path from ({x:.4g}, {y:.4g}) heading {th:.3f} rad, within "
            f"{ref.max_deviation:.3g} m of the polygon (reference.corner_deviation = {sc.reference.corner_deviation:g} m)"
        )


def _check_out(path: Path) -> None:
    """An output folder that can be written, checked before any run starts (one line, exit 1)."""
    from wmrsab.errors import WmrsabError

    if path.exists() and not path.is_dir():
        raise WmrsabError(f"--out {path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".wmrsab-probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise WmrsabError(f"--out {path}: cannot write there ({exc.strerror or exc})") from None


@contextlib.contextmanager
def _naming(source) -> Iterator[None]:
    """A scenario error raised while the run checks its keys against each other (e.g. the control
    period against the output sample) names the scenario file, as the file's own checks do."""
    try:
        yield
    except NamesItsSource:
        raise  # a damaged file, an export folder: the message names it
    except ScenarioError as exc:
        msg = str(exc)
        if source and not msg.startswith(str(source)):
            raise ScenarioError(f"{source}: {msg}") from None
        raise


def cmd_simulate(args) -> int:
    from wmrsab.report.output import write_run
    from wmrsab.simulate import run_plan

    pl = _planned(args)  # once: the reference, parameters, initial state and feasibility the run and its files share
    sc = pl.scenario
    out = Path(args.out)
    _check_out(out)
    if args.pil and (args.controller is None or args.plant == "mujoco"):
        raise ScenarioError("--pil: give --controller DIR, on the analytic plant (the MuJoCo loop runs the host build)")
    if args.plant == "mujoco":
        from wmrsab.mujoco.sim import run

        _warn_if_infeasible(pl)
        _say_reference(pl)
        with _naming(args.scenario):
            mj = run(sc, controller=args.controller, planned=pl)
        write_run(mj, out)
        _table(f"indices (77)-(80), T = {sc.simulation.T:g} s, MuJoCo plant", {"proposed": mj.indices})
        _say_actuators(mj)
        _say_turns(mj)
        print(f"{mj.status}: {mj.message}; largest wheel slip ratio {mj.extra['max_slip_ratio']:.3g}; wrote {out}")
        return 0 if mj.status == "ok" else 4
    _warn_if_infeasible(pl)
    _say_reference(pl)
    with _naming(args.scenario):
        r = run_plan(pl, controller=args.controller, pil=args.pil)
    write_run(r, out)
    if args.pil:
        n = r.extra.get("pil_instructions", {})
        if n:
            print(f"on the emulated Cortex-M4F: {n['median']:,.0f} instructions per step (median), {n['max']:,.0f} "
                  f"at most, over {n['steps']:,} steps (QEMU -icount, to {n['resolution']} instructions; not cycles)")  # fmt: skip
    _table(f"indices (77)-(80), T = {sc.simulation.T:g} s, {sc.simulation.variant} plant", {"proposed": r.indices})
    _say_actuators(r)
    _say_turns(r)
    print(f"{r.status}: {r.message}; wrote {out}")
    return 0 if r.status == "ok" else 4


def cmd_reproduce(args) -> int:
    from wmrsab.report.build import reproduce

    if _not_positive(args, "tune_trials"):  # before any run, not when the tune's section is reached
        return 2
    _check_out(Path(args.out))
    report = reproduce(Path(args.out), variant=args.variant or "derived", tune_trials=args.tune_trials)
    print(f"wrote {report}")
    return 0


def cmd_compare(args) -> int:
    import json

    import numpy as np

    from wmrsab.compare import compare
    from wmrsab.report import comparison as comparison_report
    from wmrsab.scenario import is_paper_setup

    sc = _scenario(args)
    from wmrsab.scenario import non_default

    motor = [name for name, _ in non_default(sc, ("motor",)) if name != "motor.U_max"]
    if motor:  # the comparison plant has no motors by design: said, not ignored silently
        print(
            f"wmrsab: warning: {', '.join(motor)} set: they apply to the proposed controller only; ASMDAC and "
            "ASGRC run on the torque-input plant, which has no motors",
            file=sys.stderr,
        )
    # --json alone prints and writes nothing else; a folder only when --out is given (or no --json)
    out = Path(args.out) if args.out else (None if args.json else Path("wmrsab-compare"))
    if out is not None:
        _check_out(out)
    tick = None if args.json else (lambda what: print(f"running {what} ...", file=sys.stderr))
    with _naming(args.scenario):
        c = compare(sc, progress=tick)
    if out is not None:
        comparison_report.write(c, out)
    from wmrsab.report.paper_check import PRINTED, ratios

    t, status = c.tables(), c.statuses()
    paper = is_paper_setup(sc)  # the printed values belong to the paper's scenario only
    code = 4 if any(v != "ok" for tab in status.values() for v in tab.values()) else 0
    if args.json:
        extra = {"printed": PRINTED, "ratio": ratios(t)} if paper else {}
        print(json.dumps({**t, "status": status, **extra}, allow_nan=False))
        return code
    for tab, other, title in (
        ("table5", "ASMDAC", "Table 5: proposed vs ASMDAC (torque plant), main start"),
        ("table7", "ASGRC", "Table 7: proposed vs ASGRC (torque plant), start [1, -1, pi/2]"),
    ):
        printed = {f"{k} (printed)": v for k, v in PRINTED[tab].items()} if paper else {}
        _table(
            title if paper else title.split(": ", 1)[1],
            {"proposed": t[tab]["proposed"], other: t[tab][other], **printed},
            diverged=tuple(name for name, v in status[tab].items() if v != "ok"),
        )
    for name, r in (("proposed, main start", c.proposed_main), ("proposed, start [1, -1, pi/2]", c.proposed_near)):
        _say_actuators(r, f"{name}: ")
    for name, r in (("ASMDAC", c.asmdac), ("ASGRC", c.asgrc)):
        print(f"{name}: peak |tau| {float(np.nanmax(np.abs(np.c_[r['tau1'], r['tau2']]))):.4g} N m (torque plant)")
    if not paper:
        print("(no printed values: the scenario is not the paper's, so Tables 5 and 7 do not apply)")
    if out is not None:
        print(f"wrote {out}/comparison.json, fig11_asmdac.png, fig12_asgrc.png")
    if code:
        print("wmrsab: a run diverged (marked 'diverged' above); exit 4", file=sys.stderr)
    return code


def cmd_plot(args) -> int:
    from wmrsab.result import Result

    r = Result.load(args.folder)
    out = Path(args.out) if args.out else Path(args.folder)
    _check_out(out)
    try:
        files = r.plot(out)
    except KeyError as exc:  # a column the figures draw is not in the folder's series
        raise DamagedFile(
            f"{Path(args.folder) / 'series.csv'}: damaged, {exc.args[0]}, which the figures draw"
        ) from None
    for f in files:
        print(f"wrote {f}")
    return 0


def cmd_export(args) -> int:
    from wmrsab.export import export

    sc = _scenario(args)
    info = export(sc, Path(args.out), precision=args.precision)
    hint = f"make -C {shlex.quote(str(args.out))} check"  # a folder with spaces stays one argument
    print(f"wrote {args.out} ({info['precision']} precision, T_c = {info['period']:g} s): {hint}")
    return 0


def cmd_analyse(args) -> int:
    from wmrsab import analysis_view
    from wmrsab.analysis import linearise

    out = Path(args.out)
    _check_out(out)
    with _naming(args.scenario):
        sc = _scenario(args)
        lin = linearise(sc, at=args.at)
    for line in analysis_view.lines(lin):
        print(line)
    print(f"wrote {analysis_view.figure(lin, out / 'spectral-radius.png')}")
    return 0


def _not_positive(args, *names: str) -> bool:
    """Says so in one line when a count option is below 1."""
    for name in names:
        if getattr(args, name) is not None and getattr(args, name) < 1:
            print(f"wmrsab: error: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return True
    return False


def _check_scheduler(args) -> None:
    """A --scheduler address is parsed before the spec is read or a folder made."""
    if args.scheduler is not None:
        from wmrsab.sweep.workers import scheduler_address

        scheduler_address(args.scheduler)


def cmd_sweep(args) -> int:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from wmrsab.sweep import execute
    from wmrsab.sweep import plots as sweep_plots
    from wmrsab.sweep.spec import load_spec

    if _not_positive(args, "workers"):
        return 2
    _check_scheduler(args)
    spec = load_spec(args.spec)
    out = Path(args.out)
    _check_out(out)
    columns = (
        TextColumn("sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]} runs/s"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    # redrawn at each finished batch, not by a thread: the sweep forks its workers only from a
    # process without threads (sweep/run.py)
    with Progress(*columns, auto_refresh=False) as bar:
        job = bar.add_task("sweep", total=len(spec), rate="-")
        start: list[float] = []

        def tick(done: int, total: int) -> None:
            import time

            now = time.perf_counter()
            if not start:
                start.extend([now, float(done)])
            rate = (done - start[1]) / (now - start[0]) if now > start[0] else 0.0
            bar.update(job, completed=done, rate=f"{rate:.1f}", refresh=True)

        frame = execute(spec, out, workers=args.workers, scheduler=args.scheduler, progress=tick)
    files = sweep_plots.figures(spec, frame, out, index=args.index)
    counts = frame["status"].value_counts().to_dict()
    print(f"{len(frame)} rows in {out / 'results.parquet'} ({', '.join(f'{k}: {v}' for k, v in counts.items())})")
    for f in files:
        print(f"wrote {f}")
    return 0


def cmd_tune(args) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from wmrsab.tune import run
    from wmrsab.tune.spec import load_spec

    if _not_positive(args, "workers", "trials"):
        return 2
    _check_scheduler(args)
    spec = load_spec(args.spec)
    out = Path(args.out)
    _check_out(out)
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("best feasible {task.fields[best]}"),
        TimeElapsedColumn(),
    )
    # redrawn per finished batch, not by a thread: the workers are forked (sweep/run.py); piped (no
    # terminal to redraw on) one plain line per batch instead, so a log shows the tune as it goes
    piped = not sys.stderr.isatty()
    with Progress(*columns, auto_refresh=False, disable=piped) as bar:
        jobs: dict[str, Any] = {}

        def tick(kind: str, done: int, total: int, best: float) -> None:
            label = kind if kind == "tuner" else "random search"
            shown = f"{best:.4g}" if math.isfinite(best) else "-"
            if piped:
                if done and jobs.get(kind) != done:  # each batch once (the start says nothing yet)
                    print(f"{label}: {done}/{total} trials, best feasible {shown}", file=sys.stderr, flush=True)
                    jobs[kind] = done
                return
            if kind not in jobs:
                jobs[kind] = bar.add_task(label, total=total, best="-")
            bar.update(jobs[kind], completed=done, total=total, best=shown, refresh=True)

        outcome = run(spec, out, trials=args.trials, workers=args.workers, scheduler=args.scheduler, progress=tick)
    best = outcome.best
    assert best is not None and best.params is not None  # run() raises NoFeasibleCandidate otherwise
    names = ", ".join(f"{k} = {v:.4g}" for k, v in best.params.items())
    print(
        f"best: trial {best.number}: {names}; {outcome.spec.minimize[0]} ({outcome.spec.aggregate}) {best.objectives[0]:.4g}"
    )
    for f in outcome.files:
        print(f"wrote {f}")
    return 0


EXIT_CODES = {
    0: "done",
    1: "an environment fault before any run (an --out that cannot be written, a folder another command is writing)",
    2: "bad input: one line naming the file and the field",
    3: "the generated code is stale, edited or from another checkout",
    4: "the run diverged (its series are still written)",
    5: "a sweep or tune worker died (the finished work is saved; rerun the same command)",
    6: "a tune found no feasible trial (the trials are saved)",
    130: "interrupted (Ctrl-C)",
    141: "the output pipe closed (e.g. | head)",
}

EXAMPLES = {
    "simulate": "wmrsab simulate --ic 4 -3 1.5708 --out run   # the paper's scenario from another start",
    "reproduce": "wmrsab reproduce --out report                # report/report.md and its figures",
    "compare": "wmrsab compare --json > tables.json           # Tables 5 and 7 as JSON, no folder written",
    "sweep": "wmrsab sweep examples/sweep-ics.toml --out ics  # rerun the same command to resume",
    "tune": "wmrsab tune examples/tune-actuator-limit.toml --out tuned",
    "plot": "wmrsab plot run --out figures                 # redraw a simulate folder's figures",
    "export": "wmrsab export --scenario examples/sampled-1khz.toml --out ctrl && make -C ctrl check",
    "analyse": "wmrsab analyse --scenario examples/sampled-1khz.toml --out analysis",
}


def _epilog(command: str, codes: tuple[int, ...]) -> str:
    lines = ["exit codes:"] + [f"  {c:<4} {EXIT_CODES[c]}" for c in codes]
    return "\n".join(lines + ["", "example:", f"  {EXAMPLES[command]}"])


def _command(sub, name: str, summary: str, codes: tuple[int, ...]) -> argparse.ArgumentParser:
    """A subcommand whose --help gives its summary, its exit codes and an example."""
    return sub.add_parser(
        name, help=summary, description=summary, epilog=_epilog(name, codes),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="wmrsab", description="State augmented adaptive backstepping control of a WMR.")
    ap.add_argument("--version", action="store_true", help="print the version and the generated code in use, then exit")
    sub = ap.add_subparsers(dest="command", required=True)
    s = _command(sub, "simulate", "run one scenario, write indices, series and figures", (0, 1, 2, 3, 4, 130, 141))
    s.add_argument("--scenario", type=Path, help="scenario TOML (only the keys it changes)")
    s.add_argument(
        "--ic", type=float, nargs=3, metavar=("X", "Y", "THETA"), help="initial posture: x, y in m, theta in radians"
    )
    s.add_argument("--variant", choices=["derived", "printed"], help="plant matrices: derived (default) or as printed")
    s.add_argument(
        "--plant",
        choices=["analytic", "mujoco"],
        default="analytic",
        help="analytic (generated) plant or the MuJoCo 3D model (needs wmrsab[mujoco])",
    )
    s.add_argument("--out", default="wmrsab-run", help="output folder (default: wmrsab-run)")
    s.add_argument(
        "--controller", type=Path, metavar="EXPORT_DIR",
        help="run the C of a `wmrsab export` folder in the loop (software in the loop; a sampled run)",
    )  # fmt: skip
    s.add_argument(
        "--pil", action="store_true",
        help="with --controller: run the export's step on an emulated Cortex-M4F (QEMU mps2-an386), the plant "
        "here; says the step's instruction count (needs qemu-system-arm and gcc-arm-none-eabi)",
    )  # fmt: skip
    s.add_argument("--allow-large", action="store_true", help="lift the limits on steps and stored samples")
    s.set_defaults(func=cmd_simulate)
    r = _command(sub, "reproduce", "every scenario of Section 4 into one report folder", (0, 1, 2, 3, 130, 141))
    r.add_argument("--out", default="report", help="report folder (default: report)")
    r.add_argument(
        "--variant",
        choices=["derived", "printed"],
        help="plant matrices of every run: derived from the Lagrangian (default) or (67)-(73) as printed",
    )
    r.add_argument(
        "--tune-trials", type=int, metavar="N",
        help="the report's tune with N trials instead of its spec's 300 (most of the reproduce time; the report "
        "says N): a quicker report, e.g. to check its structure",
    )  # fmt: skip
    r.set_defaults(func=cmd_reproduce)
    c = _command(sub, "compare", "Tables 5 and 7, Figs 11 and 12: proposed vs ASMDAC and ASGRC", (0, 1, 2, 3, 130, 141))
    c.add_argument("--scenario", type=Path, help="scenario TOML for the shared robot, reference and disturbance")
    c.add_argument("--out", help="output folder (default: wmrsab-compare; with --json: none unless given)")
    c.add_argument("--json", action="store_true", help="print the two tables as one JSON object to stdout")
    c.set_defaults(func=cmd_compare, ic=None)
    w = _command(
        sub,
        "sweep",
        "a grid / Monte Carlo sweep of full runs, resumable, on every core or a Dask cluster",
        (0, 1, 2, 3, 5, 130, 141),
    )
    w.add_argument("spec", type=Path, help="sweep spec TOML (see examples/sweep-ics.toml)")
    w.add_argument("--out", required=True, type=Path, help="results folder (rerun with the same spec to resume)")
    w.add_argument("--workers", type=int, help="local worker processes (default: every core)")
    w.add_argument("--scheduler", metavar="ADDRESS", help="run on an existing Dask cluster, e.g. tcp://127.0.0.1:8786")
    w.add_argument("--allow-large", action="store_true", help="lift the limits on runs, steps and stored samples")
    w.add_argument(
        "--index", choices=["e1", "e2", "e3", "e4"], help="the heat map's index (default: the one varying most)"
    )
    w.set_defaults(func=cmd_sweep)
    t = _command(
        sub,
        "tune",
        "tune gains over a set of cases within constraints (Optuna), resumable",
        (0, 1, 2, 3, 5, 6, 130, 141),
    )
    t.add_argument("spec", type=Path, help="tune spec TOML (see examples/tune-*.toml)")
    t.add_argument("--out", required=True, type=Path, help="tune folder (rerun the same command to resume)")
    t.add_argument("--trials", type=int, help="number of trials (default: the spec's [tune] trials)")
    t.add_argument("--workers", type=int, help="local worker processes (default: every core)")
    t.add_argument("--scheduler", metavar="ADDRESS", help="run on an existing Dask cluster, e.g. tcp://127.0.0.1:8786")
    t.add_argument("--allow-large", action="store_true", help="lift the limits on runs, steps and stored samples")
    t.set_defaults(func=cmd_tune)
    pl = _command(sub, "plot", "redraw the figures of a run folder written by simulate", (0, 1, 2, 130, 141))
    pl.add_argument(
        "folder", type=Path, help="a folder written by wmrsab simulate (series.csv, indices.json, scenario.json)"
    )
    pl.add_argument("--out", type=Path, help="where to draw them (default: the run folder itself)")
    pl.set_defaults(func=cmd_plot)
    ex = _command(
        sub,
        "export",
        "write the discrete controller as dependency-free C, with a replay harness",
        (0, 1, 2, 3, 130, 141),
    )
    ex.add_argument("--scenario", type=Path, help="scenario TOML whose parameters and period the export carries")
    ex.add_argument("--variant", choices=["derived", "printed"], help="plant matrices of the replay run")
    ex.add_argument("--precision", choices=["double", "single"], default="double", help="the C real type")
    ex.add_argument("--out", type=Path, required=True, help="the export folder (new, or an earlier export)")
    ex.set_defaults(func=cmd_export, ic=None)
    an = _command(
        sub, "analyse",
        "the loop linearised at its equilibrium: modes, the sampled loop's period bound and delay margin",
        (0, 1, 2, 3, 130, 141),
    )  # fmt: skip
    an.add_argument("--scenario", type=Path, help="scenario TOML on a circle or a line (its period: the margin's)")
    an.add_argument("--variant", choices=["derived"], help="plant matrices (the derived plant only)")
    an.add_argument(
        "--at", choices=["start", "settled"], default="start",
        help="the higher Taylor coefficients at their start (0) or where the continuous run leaves them",
    )  # fmt: skip
    an.add_argument("--out", default="wmrsab-analysis", help="folder of the figure (default: wmrsab-analysis)")
    an.set_defaults(func=cmd_analyse, ic=None)
    return ap


def version_text() -> str:
    """The package version and the generated code in use: its manifest hash and its folder."""
    from wmrsab import __version__
    from wmrsab._runtime.generated import generated_dir, manifest_digest

    root = generated_dir()
    return f"wmrsab {__version__}; generated code manifest {manifest_digest(root)} in {root}"


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"wmrsab: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """The command line; leaves the caller's warning display and environment as it found them
    (so that tests and other programs can call it in-process)."""
    import warnings

    import numpy as np

    # a run that diverges fills its series with inf and NaN, which its status reports; numpy's own
    # floating-point warnings about them ("invalid value encountered", "All-NaN slice") are not news
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.showwarning = _one_line_warning
        warnings.filterwarnings("ignore", r"(All-NaN (slice|axis)|Mean of empty slice)", RuntimeWarning)
        saved = os.environ.get("WMRSAB_ALLOW_LARGE")
        try:
            return _main(sys.argv[1:] if argv is None else argv)
        finally:
            if saved is None:
                os.environ.pop("WMRSAB_ALLOW_LARGE", None)
            else:
                os.environ["WMRSAB_ALLOW_LARGE"] = saved


def _main(argv: list[str]) -> int:
    from wmrsab._runtime.generated import refuse_other_checkout

    try:
        if argv[:1] == ["--version"]:
            print(version_text())
            return 0
        try:
            os.getcwd()
        except FileNotFoundError:
            raise WmrsabError(
                "the working folder no longer exists (deleted while in it); cd to an existing one"
            ) from None
        args = build_parser().parse_args(argv)
        if getattr(args, "allow_large", False):
            os.environ["WMRSAB_ALLOW_LARGE"] = "1"  # read by the size checks, and by forked workers
        refuse_other_checkout()
        return int(args.func(args))
    except WmrsabError as exc:
        print(f"wmrsab: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("wmrsab: interrupted", file=sys.stderr)
        return 130
    except SystemError as exc:
        # Ctrl-C inside a CasADi call: its SWIG wrapper turns the pending KeyboardInterrupt into
        # "returned a result with an exception set", chained to the interrupt
        if not isinstance(exc.__cause__ or exc.__context__, KeyboardInterrupt):
            raise
        print("wmrsab: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader (e.g. `| head`) stopped reading: quietly, with stdout pointed at nothing so
        # that the interpreter's own flush at exit does not fail again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except OSError as exc:
        # the environment failed under a command that had started: a full disk or a file size
        # limit, a file where a folder should be (or the reverse), a deleted working folder. Every
        # file written before stays (parts, rows); one line names the file and the cause.
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"wmrsab: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
