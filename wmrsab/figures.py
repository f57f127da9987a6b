"""The figures of a run in the manner of the paper's Figs 4-8, and the helpers every figure of the
package shares (report/, sweep/, tune/ and Result.plot draw with them): PNG, no pyplot."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import NullLocator

from wmrsab.scenario import follows_paper_reference

if TYPE_CHECKING:
    from wmrsab.result import Result


class Run(Protocol):
    """What a figure needs of a run (a Result, a MuJoCo run, a comparison run)."""

    t: np.ndarray

    @property
    def q(self) -> np.ndarray: ...

    @property
    def q_ref(self) -> np.ndarray: ...

    def __getitem__(self, name: str) -> np.ndarray: ...


def stall_torque(motor) -> float:
    """The largest wheel torque a motor gives at U_max (at rest, no back EMF): K_m U_max / (R_m r_g),
    the torque plant's counterpart of +-U_max."""
    return float(motor.K_m * motor.U_max / (motor.R_m * motor.r_g))


def draw_limit(ax, limit: float, label: str) -> None:
    """+-limit as red dashed lines, kept in view."""
    for k, h in enumerate((limit, -limit)):
        ax.axhline(h, color="r", ls="--", lw=0.8, label=label if k == 0 else None)


def subplots(*grid: int, figsize: tuple[float, float], **kw):
    """A Figure object and its axes (no pyplot: the caller's matplotlib backend is left alone)."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*grid, **kw)


def save(fig, path: Path) -> Path:
    """Write fig to path (PNG, 110 dpi), laid out tight unless it has its own layout engine."""
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _diverged(r) -> str | None:
    """The divergence message of a run, or None when it completed."""
    return getattr(r, "message", "diverged") if getattr(r, "status", "ok") != "ok" else None


def draw_reference(ax, r: Run) -> None:
    """The reference path on top of everything: dashed, its start marked, arrows for the direction."""
    qr = r.q_ref
    ax.plot(qr[:, 0], qr[:, 1], "k--", lw=1.6, label="reference", zorder=6)
    ax.plot(qr[0, 0], qr[0, 1], "ks", ms=6, mfc="white", zorder=7, label="reference start")
    n = len(qr)
    for k in np.linspace(n // 16, n - 2, 6).astype(int) if n > 20 else []:
        ax.annotate(
            "", xy=qr[k + 1, :2], xytext=qr[k, :2], zorder=7,
            arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.2, "mutation_scale": 14},
        )  # fmt: skip


MAX_FILE_MARKS = 60  # a logged path's samples drawn, at most


def draw_waypoints(ax, r: Run) -> None:
    """The data a path was made from: a waypoint polygon with its points, or a file's samples (thinned)."""
    ref: Any = getattr(r, "reference", None)
    pts = getattr(ref, "polygon", None)
    if pts is None:
        return
    if ref.shape == "waypoints":
        ring = np.vstack([pts, pts[:1]]) if ref.closed else pts
        ax.plot(ring[:, 0], ring[:, 1], color="0.6", lw=0.8, zorder=2, label="waypoint polygon")
        ax.plot(pts[:, 0], pts[:, 1], "D", color="0.3", ms=5, zorder=7, label="waypoints")
    else:
        step = max(1, math.ceil(len(pts) / MAX_FILE_MARKS))
        ax.plot(pts[::step, 0], pts[::step, 1], ".", color="0.3", ms=4, zorder=7, label=f"file samples (1 in {step})")


def set_path_axes(ax) -> None:
    """Equal scales, unless the path is so elongated (a lane change) that they would hide its shape."""
    ax.relim()
    ax.autoscale_view()
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    wide, tall = x1 - x0, y1 - y0
    if max(wide, tall) > ELONGATED * max(min(wide, tall), 1e-12):
        ax.set_aspect("auto")
        ax.text(0.99, 0.01, "axes not to scale", transform=ax.transAxes, fontsize=7, ha="right", va="bottom")
    else:
        ax.set_aspect("equal", adjustable="datalim")


def keep_in_view(ax, settled: Sequence[Run], first: Run) -> None:
    """Axes set by the reference and the completed runs: a diverged path leaves the view, not stretches it."""
    xy = np.vstack([first.q_ref[:, :2], *[r.q[:, :2] for r in settled]])
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    lo, hi = xy.min(0), xy.max(0)
    pad = 0.08 * float(max(hi - lo)) or 1.0
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    if ax.get_aspect() == 1.0:  # equal scales kept by the box, not by the (now fixed) limits
        ax.set_aspect("equal", adjustable="box")


ELONGATED = 4.0  # a path this many times longer than wide is drawn with unequal scales


def draw_robot(ax, r: Run, label: str) -> None:
    """A robot path; a diverged run is drawn dotted and grey, its last finite point marked x."""
    q = r.q
    ok = np.all(np.isfinite(q[:, :2]), axis=1)
    why = _diverged(r)
    if why is None:
        (line,) = ax.plot(q[:, 0], q[:, 1], lw=1.2, label=label, zorder=4)
    else:
        last = np.flatnonzero(ok)[-1]
        t_div = getattr(r, "extra", {}).get("t_diverged", r.t[last])
        (line,) = ax.plot(
            q[ok, 0], q[ok, 1], ":", color="0.5", lw=1.2, label=f"{label}: DIVERGED at t = {t_div:.4g} s", zorder=4
        )
        ax.plot(q[last, 0], q[last, 1], "rx", ms=9, mew=2, zorder=8)
    ax.plot(q[0, 0], q[0, 1], "o", ms=5, color=line.get_color(), zorder=5)


def path_xy(results: Sequence[Run], labels: Sequence[str], path: Path, title: str) -> Path:
    """Fig 4 / Fig 8: reference and real paths in the XY plane (o: each robot's start)."""
    fig, ax = subplots(figsize=(6, 6))
    for r, lab in zip(results, labels):
        draw_robot(ax, r, lab)
    draw_reference(ax, results[0])
    draw_waypoints(ax, results[0])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    set_path_axes(ax)
    if any(_diverged(r) for r in results):
        keep_in_view(ax, [r for r in results if _diverged(r) is None], results[0])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best", framealpha=0.8)
    ax.set_title(title + "\n(o: robot start)", fontsize=10)
    return save(fig, path)


def _series(
    r: Run,
    names: Sequence[str],
    ylabels: Sequence[str],
    path: Path,
    title: str,
    *,
    hlines: Sequence[float] = (),
    hline_label: str = "",
    log: bool = False,
    zoom: float = 0.0,
    caption: str = "",
    line_label: str = "",
    robust: bool = False,
    ratio: bool = False,
    zoom_run: Run | None = None,
) -> Path:
    """Stacked time series; zoom > 0 adds a right column with the first `zoom` seconds, so that a
    start-up spike does not squash the rest (the left column is then scaled to t > zoom). A blown-up
    series (robust) is drawn on a log axis when it is a ratio (>= 0 by nature), else symlog.
    zoom_run: the same run's first seconds sampled at every controller update (a sampled run's
    output samples alias its held steps and its noise), drawn in the zoom column instead."""
    zoom = zoom if zoom > 0 and r.t[-1] > 2 * zoom else 0.0  # a short run needs no zoom column
    cols = 2 if zoom > 0 else 1
    fig, axes = subplots(
        len(names), cols, figsize=(7 + 3.5 * (cols - 1), 1.9 * len(names) + 0.4), squeeze=False,
        gridspec_kw={"width_ratios": [2, 1][:cols]},
    )  # fmt: skip
    for k, (name, lab) in enumerate(zip(names, ylabels)):
        y = r[name]
        ax = axes[k, 0]
        if log:
            ax.semilogy(r.t, np.maximum(y, 1e-300), lw=1)
            rises = np.flatnonzero(np.diff(y) > 1e-9 * max(1.0, float(np.nanmax(np.abs(y)))))
            if len(rises):
                ax.plot(r.t[rises + 1], y[rises + 1], "r.", ms=3, label=f"rises ({len(rises)})")
                ax.legend(fontsize=7)
        else:
            ax.plot(r.t, y, lw=1, label=line_label or None)
            if robust and hlines and _diverged(r) is not None:
                # a blow-up: linear within the limits, logarithmic beyond, so both stay readable
                limit, peak = float(max(np.abs(hlines))), float(np.nanmax(np.abs(y)))
                if peak > 10 * limit and ratio:  # a ratio: log scale (a voltage may be all positive too)
                    ax.set_yscale("log")
                    ax.set_ylim(bottom=0.1 * limit)
                elif peak > 10 * limit:
                    ax.set_yscale("symlog", linthresh=limit)
                    # at most about five decades labelled a side, no minor ticks: a 1e300 V blow-up
                    # labelled every other decade drew 300 labels a panel (25 s a figure)
                    first, last = math.ceil(math.log10(limit)) + 1, math.ceil(math.log10(peak))
                    step = max(2, math.ceil((last - first + 1) / 5))
                    decades = [10.0**k for k in [*range(first, last, step), last] if k >= first]
                    ax.set_yticks([-d for d in reversed(decades)] + [-limit, 0.0, limit] + decades)
                    ax.yaxis.set_minor_locator(NullLocator())
            elif robust:
                clip_spikes(ax, r.t, y, hlines)
        for h in hlines:
            ax.axhline(h, color="r", ls="--", lw=0.8, label=hline_label if h == hlines[0] else None)
        if (hlines and hline_label) or line_label:
            # a ratio's flag level sits high on its log axis: "best" keeps the legend off that line
            ax.legend(fontsize=7, loc="best" if ratio else "upper right")
        if zoom > 0:
            late = y[(r.t > zoom) & np.isfinite(y)]
            if len(late):
                # the reference lines (e.g. +-U_max) stay in view: a limit off the axes says nothing
                lo, hi = min([float(late.min()), *hlines]), max([float(late.max()), *hlines])
                pad = 0.1 * (hi - lo) or 1e-12
                ax.set_ylim(lo - pad, hi + pad)
            zx = axes[k, 1]
            z = zoom_run if zoom_run is not None else r
            early = z.t <= zoom
            held = zoom_run is not None  # every controller update: U is held between them
            zx.plot(z.t[early], z[name][early], lw=1, drawstyle="steps-post" if held else "default")
            for h in hlines:
                zx.axhline(h, color="r", ls="--", lw=0.8)
            zx.grid(alpha=0.3)
            zx.set_ylabel(lab)
            if k == 0:
                every = (
                    f"every update, T_c = {1e3 * zoom_run.t[1]:g} ms"
                    if zoom_run is not None
                    else (f"output samples every {1e3 * (r.t[1] - r.t[0]):g} ms" if len(r.t) > 1 else "output samples")
                )
                zx.set_title(f"first {zoom:g} s ({every})", fontsize=9)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t (s)")
    if zoom > 0:
        axes[-1, 1].set_xlabel("t (s)")
    if _diverged(r) is not None:
        t_div = getattr(r, "extra", {}).get("t_diverged", r.t[-1])
        title += f"\nDIVERGED at t = {t_div:.4g} s"
    axes[0, 0].set_title(title + (f" (left: scaled to t > {zoom:g} s)" if zoom > 0 else ""), fontsize=10)
    if caption:
        fig.text(0.01, 0.005, caption, fontsize=7, ha="left", va="bottom")
        fig.tight_layout(rect=(0, 0.03, 1, 1))
    return save(fig, path)


def clip_spikes(ax, t: np.ndarray, y: np.ndarray, hlines: Sequence[float]) -> None:
    """A y range set by the bulk of the samples (99.5th percentile) when a few spikes would flatten
    the rest; the largest value is then written on the axes."""
    finite = np.abs(y[np.isfinite(y)])
    if len(finite) < 20:
        return
    bulk = float(np.percentile(finite, 99.5))
    peak = float(finite.max())
    top = 1.3 * max([bulk, *np.abs(hlines)])
    if peak > 2 * top:
        ax.set_ylim(-0.05 * top if y.min() >= 0 else -top, top)
        k = int(np.nanargmax(np.abs(y)))
        ax.text(0.01, 0.95, f"peak {y[k]:.3g} at t = {t[k]:.4g} s (off scale)", transform=ax.transAxes,
                fontsize=7, va="top", color="r")  # fmt: skip


ZOOM = 5.0  # s: the zoom column of the error and voltage figures
DENSE_LIMIT = 50_000  # updates a zoom re-run may take (beyond: the output samples are drawn)


def _dense_start(r: Run, zoom: float) -> Run | None:
    """A sampled run's first zoom seconds again, one sample per controller update, so that the zoom
    shows the held steps (the 0.05 s output samples alias a 1 kHz loop and its noise). The run is
    deterministic (the noise seeded per update), so these are the same updates. None for a
    continuous run, a run of an exported controller or loaded from a folder (no plan), a short
    or diverged run, or one whose updates would exceed DENSE_LIMIT."""
    pl, sc, extra = getattr(r, "plan", None), getattr(r, "scenario", None), getattr(r, "extra", {})
    period = extra.get("control_period", 0.0)  # a sampled run's, and the MuJoCo plant's (always sampled)
    if pl is None or sc is None or not period or _diverged(r) is not None or r.t[-1] <= 2 * zoom:
        return None
    if extra.get("controller_folder") or zoom / period > DENSE_LIMIT or r.t[1] - r.t[0] <= period:
        return None
    from wmrsab.errors import WmrsabError
    from wmrsab.scenario import with_changes

    h_max = min(sc.simulation.h_max, period)  # the same steps: one per period where h_max >= T_c
    short = with_changes(sc, {"simulation": {"T": zoom, "sample": period, "h_max": h_max}})
    try:
        if getattr(r, "plant", "") == "MuJoCo":
            from wmrsab.mujoco.sim import run

            return run(short, control_period=period)  # the period the run had, whoever chose it
        from wmrsab.simulate import simulate

        return simulate(short)
    except WmrsabError:  # a figure's extra: the zoom falls back to the output samples
        return None


def paper_figures(r: Run, out: Path, prefix: str = "", plant: str = "") -> list[Path]:
    """Figs 4-7 analogues of one run; `plant` names the plant or variant in every title."""
    out.mkdir(parents=True, exist_ok=True)
    tag = f" — {plant}" if plant else ""
    sc = getattr(r, "scenario", None)
    paper = sc is not None and follows_paper_reference(sc)

    def fig(n: int) -> str:
        return f" (Fig {n})" if paper else ""

    files = [path_xy([r], ["robot"], out / f"{prefix}fig4_path.png", f"Tracking performance{fig(4)}{tag}")]
    dense = _dense_start(r, ZOOM)
    files.append(
        _series(
            r,
            ["e_p1", "e_p2", "e_p3"],
            ["e_p1 (m)", "e_p2 (m)", "e_p3 (rad)"],
            out / f"{prefix}fig5_posture_error.png",
            f"Posture tracking error (17){fig(5)}{tag}",
            caption="e_p3 = theta_ref - theta as integrated (not wrapped to (-pi, pi]), as the index e2 of (78) uses it.",
        )
    )
    files.append(
        _series(
            r,
            ["e1", "e2", "edot1", "edot2"],
            ["e_1 (m)", "e_2 (rad)", "ė_1 (m/s)", "ė_2 (rad/s)"],
            out / f"{prefix}fig6_task_errors.png",
            f"Task-space errors e, ė{fig(6)}{tag}",
            zoom=ZOOM,
            zoom_run=dense,
        )
    )
    umax = getattr(getattr(getattr(r, "scenario", None), "motor", None), "U_max", None)
    files.append(
        _series(
            r,
            ["U1", "U2"],
            ["U_1 left (V)", "U_2 right (V)"],
            out / f"{prefix}fig7_voltages.png",
            f"Control efforts (63){fig(7)}{tag}",
            hlines=(umax, -umax) if umax else (),
            hline_label=f"±U_max = {umax:g} V" if umax else "",
            zoom=ZOOM,
            robust=_diverged(r) is not None,
            zoom_run=dense,
        )
    )
    return files


def slip_figure(r: Result, path: Path) -> Path:
    """The MuJoCo plant's wheel slip ratio, with the level the report flags."""
    from wmrsab.mujoco import SLIP_FLAG

    return _series(
        r, ["slip_ratio"], ["wheel slip ratio (-)"], path,
        "Wheel slip ratio |r_w φ' - v| / |v| (largest per sample) — MuJoCo plant",
        hlines=(SLIP_FLAG,), hline_label=f"ratio {SLIP_FLAG:g} (flagged in the report)",
        line_label="slip ratio", robust=True, ratio=True,
    )  # fmt: skip


def traction_figure(r: Result, path: Path, plant: str) -> Path:
    """|U|(t) against U_max above mu_required(t) against the ground's mu: where the run leaves the
    drive's and the no-slip model's limits. The curves are the output samples; the titles give
    the peaks watched at every step."""
    a = r.actuators()
    fig, (top, bottom) = subplots(2, 1, figsize=(7, 5.5), sharex=True)
    top.plot(r.t, np.maximum(np.abs(r["U1_raw"]), np.abs(r["U2_raw"])), lw=1, label="max(|U1|, |U2|) demanded")
    top.axhline(a["U_max"], color="r", ls="--", lw=0.8, label=f"U_max = {a['U_max']:g} V")
    clip_spikes(top, r.t, np.maximum(np.abs(r["U1_raw"]), np.abs(r["U2_raw"])), (a["U_max"],))
    top.set_ylabel("|U| (V)")
    top.set_title(
        f"Voltage demand: peak {a['peak_abs_U']:.3g} V ({a['peaks_at']}; curve: the output samples) — {plant}",
        fontsize=10,
    )
    mu = float(r.scenario.ground.mu)
    bottom.plot(r.t, r["mu_required"], lw=1, color="C1", label="mu_required (no slip)")
    bottom.axhline(mu, color="r", ls="--", lw=0.8, label=f"ground mu = {mu:g}")
    bottom.set_yscale("log")
    bottom.set_ylabel("friction coefficient (-)")
    peak = a.get("peak_mu_required", float(np.nanmax(r["mu_required"])))
    above = a.get("time_above_mu", float("nan"))
    bottom.set_title(
        f"Traction the rolling constraint (27) needs: peak {peak:.3g}, above mu for {above:.3g} s", fontsize=10
    )
    bottom.set_xlabel("t (s)")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return save(fig, path)


def figures(r: Result, out: Path, prefix: str = "", plant: str = "") -> list[Path]:
    """Figs 4-7 analogues and the diagnostics of one run (of the MuJoCo plant: and its slip)."""
    if r.engine == "mujoco":
        return [*paper_figures(r, out, prefix, "MuJoCo plant"), slip_figure(r, out / f"{prefix}slip.png")]
    plant = plant or f"{r.scenario.simulation.variant} plant"
    if r.scenario.controller.period > 0:  # a sampled run: said in every title, and only its outputs drawn
        return paper_figures(r, out, prefix, f"{plant}, controller every {r.scenario.controller.period * 1e3:g} ms")
    files = paper_figures(r, out, prefix, plant)
    if "mu_required" in r.columns:
        files.append(traction_figure(r, out / f"{prefix}traction.png", plant))
    files.append(
        _series(
            r,
            ["V_k", "V3_track"],
            ["V_k (-)", "V3, tracking part (-)"],
            out / f"{prefix}lyapunov.png",
            f"Lyapunov functions (24), (60) along the run — {plant}",
            log=True,
        )
    )
    fig, axes = subplots(4, 1, figsize=(7, 7.5), sharex=True)
    for i in (1, 2):
        ax, dx = axes[2 * i - 2], axes[2 * i - 1]
        ax.plot(r.t, r[f"H{i}"], lw=1, label=rf"true $H_{i} = U_{i} - \ddot h_{i}$")
        ax.plot(r.t, r[f"H_hat{i}"], lw=1, ls="--", label=rf"estimate $\hat H_{i} = \hat\Theta_{i}^T Y_{i}$")
        ax.set_ylabel(f"H_{i} (V)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        # the two curves agree to within a line's width: their difference on its own scale
        dx.plot(r.t, r[f"H{i}"] - r[f"H_hat{i}"], lw=1, color="C2")
        dx.set_ylabel(f"H_{i} - Ĥ_{i} (V)")
        dx.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"Lumped dynamics H (35) and its Taylor estimate (42) — {plant}", fontsize=10)
    files.append(save(fig, out / f"{prefix}H_vs_estimate.png"))
    return files


STALL_IN_VIEW = 4.0  # the stall torque is drawn when the torques reach at least this fraction of it


def comparison_figure(
    proposed: Run, other: Run, other_label: str, error_names: Sequence[str], path: Path, title: str
) -> Path:
    """Figs 11 / 12: both paths against the reference; posture errors, task errors e, ė and the
    control effort of each controller over time (voltages for the proposed, wheel torques for the other)."""
    fig = Figure(figsize=(16, 8), layout="constrained")  # tight_layout cannot lay out unequal spans
    rows = 12  # a common multiple of the panels per column (3 posture errors, 4 task errors, 2 efforts)
    grid = fig.add_gridspec(rows, 4, width_ratios=[1.5, 1, 1, 1])
    ax = fig.add_subplot(grid[:, 0])
    draw_robot(ax, proposed, "proposed (motor plant)")
    draw_robot(ax, other, f"{other_label} (torque plant)")
    draw_reference(ax, proposed)
    draw_waypoints(ax, proposed)
    set_path_axes(ax)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=10)
    offset = math.hypot(float(other["e_p1"][-1]), float(other["e_p2"][-1]))
    if _diverged(other) is None and offset > 0.05:  # in the title: a note on the axes covers the legend
        ax.set_title(f"{title}\n{other_label} tracks with a lasting offset: final position error {offset:.2f} m",
                     fontsize=10)  # fmt: skip
    shown = {"e_p1": "e_p1 (m)", "e_p2": "e_p2 (m)", "e_p3": "e_p3 (rad)", "e1": "e_1 (m)", "e2": "e_2 (rad)",
             "edot1": "ė_1 (m/s)", "edot2": "ė_2 (rad/s)"}  # fmt: skip
    other_names = set(getattr(other, "series_names", ()))
    columns = [list(error_names), ["e1", "e2", "edot1", "edot2"]]
    for c, names in enumerate(columns, start=1):
        span = rows // len(names)
        for k, name in enumerate(names):
            axk = fig.add_subplot(grid[k * span : (k + 1) * span, c])
            axk.plot(proposed.t, proposed[name], lw=1, label="proposed")
            if not other_names or name in other_names:
                axk.plot(other.t, other[name], lw=1, label=other_label)
            else:
                axk.text(0.98, 0.04, f"not defined for {other_label}", transform=axk.transAxes, fontsize=7,
                         ha="right", va="bottom")  # fmt: skip
            axk.set_ylabel(shown.get(name, name))
            axk.grid(alpha=0.3)
            axk.legend(fontsize=6)  # every panel: the reader of one panel needs no other
            if k == len(names) - 1:
                axk.set_xlabel("t (s)")
    motor = proposed.scenario.motor  # type: ignore[attr-defined]
    axu = fig.add_subplot(grid[: rows // 2, 3])
    for i in (1, 2):
        axu.plot(proposed.t, proposed[f"U{i}"], lw=1, label=f"U_{i}")
    draw_limit(axu, motor.U_max, f"±U_max = {motor.U_max:g} V")
    axu.set_ylabel("proposed: U (V)")
    axu.grid(alpha=0.3)
    axu.legend(fontsize=7)
    axt = fig.add_subplot(grid[rows // 2 :, 3])
    for i in (1, 2):
        axt.plot(other.t, other[f"tau{i}"], lw=1, label=f"tau_{i}")
    stall = stall_torque(motor)
    peak = max(float(np.nanmax(np.abs(other[f"tau{i}"]), initial=0.0)) for i in (1, 2))
    if peak >= stall / STALL_IN_VIEW:
        draw_limit(axt, stall, f"± wheel torque at U_max, stalled = {stall:.3g} N m")
    else:  # drawn, its lines would flatten torques many times smaller: said instead
        axt.plot([], [], " ", label=f"stall torque at U_max {stall:.3g} N m, off the axis")
    axt.set_ylabel(f"{other_label}: wheel torque (N m)")
    axt.set_xlabel("t (s)")
    axt.grid(alpha=0.3)
    axt.legend(fontsize=7, loc="best")  # off the curves: the torques swing over the whole panel
    return save(fig, path)
