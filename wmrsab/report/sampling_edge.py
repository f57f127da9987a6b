"""The report's local period bound (wmrsab.analysis) beside the simulated edge: the largest control
period at which the sampled loop still converges, located by bisection to within EDGE_RATIO, from
1 cm / 0.01 rad off the settled loop, from the main start and from the six of (76)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.ticker import ScalarFormatter

from wmrsab import figures
from wmrsab.sweep.run import SETTLE_HEADING, SETTLE_POSITION

EDGE_RATIO = 1.1  # the bracket [lo, hi] of each edge ends within 10 %
LOW = 0.005  # s: the bisection's lower end (every start settles there: the report's table)
NEAR = (0.01, 0.0, 0.01)  # m, m, rad: the small start, off the settled loop
SMOOTH_ROW = "the same, switching = 'smooth' (tanh(s / eps_s))"


def _final_error(r: Any) -> tuple[float, float]:
    pos = float(np.hypot(r["e_p1"][-1], r["e_p2"][-1]))
    return pos, float(abs(np.angle(np.exp(1j * r["e_p3"][-1]))))


def _converges(r: Any, start_pos: float) -> bool:
    """ok, and at T within 5 cm / 0.05 rad and below a tenth of the start's position error."""
    if r.status != "ok":
        return False
    pos, head = _final_error(r)
    return pos < min(SETTLE_POSITION, 0.1 * start_pos) and head < SETTLE_HEADING


def _edge(run, start_pos: float, high: float) -> dict[str, Any]:
    """Bisect (in log) the period between LOW (converges) and high (does not) to EDGE_RATIO."""
    lo, hi = LOW, high
    first = run(lo)
    if not _converges(first, start_pos):
        return {"lo": math.nan, "hi": lo, "failed": _failure(first), "edge_peak": math.nan, "runs": 1}
    last = run(hi)
    if _converges(last, start_pos):
        return {"lo": hi, "hi": math.inf, "failed": None, "edge_peak": _peak(last), "runs": 2}
    failed, runs, edge_peak = _failure(last), 2, _peak(first)
    while hi / lo > EDGE_RATIO:
        mid = math.sqrt(lo * hi)
        r = run(mid)
        runs += 1
        if _converges(r, start_pos):
            lo, edge_peak = mid, _peak(r)
        else:
            hi, failed = mid, _failure(r)
    return {"lo": lo, "hi": hi, "failed": failed, "edge_peak": edge_peak, "runs": runs}


def _peak(r: Any) -> float:
    """The law's largest demand |U_raw| over a run, at every update."""
    return float(r.extra["dense"]["peak_abs_U"])


def _failure(r: Any) -> dict[str, float | str]:
    """How a run that does not converge ends (a diverged run's demand is the blow-up's, not the
    law's: the edge's run says what the law asks)."""
    return {
        "status": r.status,
        "t_diverged": float(r.extra.get("t_diverged", math.nan)),
        "final_pos": _final_error(r)[0] if r.status == "ok" else math.nan,
    }


def study(base: Any, starts: list[list[float]]) -> dict[str, Any]:
    """The bound and each start's edge: the small start on the linearised scenario (disturbance off),
    the large ones on the report's base (as its sampling table)."""
    from wmrsab.analysis import linearise, settled_plan
    from wmrsab.plan import plan
    from wmrsab.sampled import simulate_sampled
    from wmrsab.scenario import with_changes

    lin = linearise(base)
    bound = lin.period_bound()
    high = 1.5 * bound
    edges = {}
    smooth = linearise(with_changes(base, {"simulation": {"switching": "smooth"}}))
    for name, near_lin in (("1 cm / 0.01 rad off the settled loop", lin), (SMOOTH_ROW, smooth)):

        def near(T: float, near_lin: Any = near_lin) -> Any:
            return simulate_sampled(settled_plan(near_lin, NEAR, period=T), "compiled")

        b = near_lin.period_bound()
        edges[name] = {**_edge(near, math.hypot(NEAR[0], NEAR[1]), 1.5 * b), "bound": b}
    for i, q in enumerate(starts):
        label = f"{'main start' if i == 0 else f'(76) start {i}'} {tuple(round(v, 3) for v in q)}"
        sc = with_changes(base, {"initial": {"q": q}})
        planned = plan(sc)
        ref, x0 = planned.reference, planned.x0_by_name

        def big(T: float, sc: Any = sc, ref: Any = ref) -> Any:
            return simulate_sampled(plan(with_changes(sc, {"controller": {"period": T}}), ref), "compiled")

        start_pos = math.hypot(x0["x_ref"] - q[0], x0["y_ref"] - q[1])
        edges[label] = {**_edge(big, start_pos, high), "bound": bound}
    return {"bound": bound, "bound_delay_1": lin.period_bound(1), "edges": edges, "U_max": base.motor.U_max}


def figure(s: dict[str, Any], path: Path) -> Path:
    """Each start's edge bracket against the local bound."""
    labels = list(s["edges"])
    fig, ax = figures.subplots(figsize=(9, 4.8))
    for k, name in enumerate(labels):
        e = s["edges"][name]
        lo, hi = e["lo"], min(e["hi"], 2 * s["bound"])
        if math.isfinite(lo):
            ax.plot([k, k], [lo * 1e3, hi * 1e3], color="C0", lw=6, solid_capstyle="butt",
                    label="simulated edge: converges at the lower end, not at the upper" if k == 0 else None)  # fmt: skip
    ax.axhline(s["bound"] * 1e3, color="C3", ls="--", label=f"local bound {s['bound'] * 1e3:.4g} ms (linearised)")
    ax.axhline(
        s["bound_delay_1"] * 1e3, color="C1", ls=":", label=f"with 1 period of delay {s['bound_delay_1'] * 1e3:.4g} ms"
    )
    short = ["1 cm off\n(sign)", "1 cm off\n(smooth)", "main\nstart", *(f"(76)\nstart {i}" for i in range(1, 7))]
    ax.set_xticks(range(len(labels)), short[: len(labels)], fontsize=8)
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.yaxis.set_minor_formatter(ScalarFormatter())
    ax.set_ylabel("control period T_c (ms)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, loc="lower left")
    ax.set_title("The sampled loop's edge by simulation (bisection to 10 %) beside the local period bound")
    return figures.save(fig, path)


def _row(name: str, e: dict[str, Any]) -> str:
    f = e["failed"] or {}
    ends = "–"
    if f:
        ends = (
            f"diverged at t = {f['t_diverged']:.3g} s"
            if f["status"] != "ok"
            else f"ok, {f['final_pos'] * 100:.3g} cm off at T"
        )
    ratio = e["lo"] / e["bound"] if math.isfinite(e["lo"]) else math.nan
    peak = "–" if not np.isfinite(e["edge_peak"]) else f"{e['edge_peak']:.3g}"
    return f"| {name} | {e['bound'] * 1e3:.4g} | {e['lo'] * 1e3:.4g} | {e['hi'] * 1e3:.4g} | {ratio:.2f} | {peak} | {ends} |\n"


def section(s: dict[str, Any], folder: str) -> str:
    bound = s["bound"]
    intro = (
        "`wmrsab analyse` linearises the sampled loop at its equilibrium (disturbances off, saturation inactive, the "
        "higher Taylor coefficients held at 0; `docs/analysis.md`): the spectral radius of its one-period map reaches 1 "
        f"at **T_c = {bound * 1e3:.4g} ms** (with one period of delay at {s['bound_delay_1'] * 1e3:.4g} ms). The "
        "simulated edge is the largest period at which a run converges (status ok, and at T within "
        f"{SETTLE_POSITION * 100:g} cm / {SETTLE_HEADING:g} rad and below a tenth of its start's position error), "
        f"bisected between {LOW * 1e3:g} ms and 1.5 x the bound until the bracket is within "
        f"{(EDGE_RATIO - 1) * 100:.0f} %; the sampled output sample is the whole number of periods nearest 50 ms.\n\n"
    )
    head = (
        "| start | local bound (ms) | converges at (ms) | not at (ms) | edge / bound | peak \\|U\\| demanded at the edge "
        "(V) | the first period that fails: how it ends |\n|---|---|---|---|---|---|---|\n"
    )
    rows = list(s["edges"].values())
    near, smooth, large = rows[0], rows[1], [e for e in rows[2:] if math.isfinite(e["lo"])]
    low = min(e["lo"] for e in large)
    peaks = [e["edge_peak"] for e in large]
    why = (
        f"\nFrom 1 cm off the settled loop the simulated edge is {near['lo'] / near['bound']:.2f}–"
        f"{near['hi'] / near['bound']:.2f} x the bound with the printed sign term of (63), and "
        f"{smooth['lo'] / smooth['bound']:.2f}–{smooth['hi'] / smooth['bound']:.2f} x its own bound with the smoothed "
        "one: the linearisation locates the edge of the linear loop, and the sign term (no slope, so outside the "
        "linear loop), held over a period as rho sign(s_k), moves it below the bound (its run diverges late, after a "
        f"slow growth). From the large starts the edge is lower still (down to {low * 1e3:.4g} ms, "
        f"{low / bound:.2f} x the bound): those runs (with the report's disturbance, as the table above) start from "
        "rest with Θ̂ = 0, metres and radians off; at their edge the law already asks for "
        f"{min(peaks):.3g} to {max(peaks):.3g} V (U_max = {s['U_max']:g} V; {near['edge_peak']:.3g} V from 1 cm off), "
        "and the first period that fails diverges within seconds, in the transient, where the speeds, currents and "
        "Θ̂_i0 are far from the steady values the linearisation is taken at. The local bound is an upper limit for "
        "such starts, not a promise.\n\n"
    )
    body = "".join(_row(name, e) for name, e in s["edges"].items())
    return (
        "### The local bound beside the simulated edge\n\n"
        + intro + head + body + why + f"![sampling edge]({folder}/sampling-edge.png)\n\n"
    )  # fmt: skip
