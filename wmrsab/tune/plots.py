"""A tune's figures: the optimisation history beside random search, the Pareto front of two
objectives, and the tuned gains' runs on every case beside the base's."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab import figures as shared  # the helpers every figure shares
from wmrsab.figures import subplots
from wmrsab.tune.judge import objective_words


def _best_so_far(frame, name: str) -> tuple[np.ndarray, np.ndarray]:
    f = frame.sort_values("trial")
    vals = np.where(f["status"] == "ok", f[name].astype(float), np.inf)
    best = np.minimum.accumulate(vals)
    return f["trial"].to_numpy() + 1, np.where(np.isfinite(best), best, np.nan)


SAMPLER_WORDS = {"cmaes": "CMA-ES", "tpe": "TPE", "random": "random search"}


def history(
    frame, name: str, base_value: float | None, base_label: str, path: Path, sampler: str = "tpe", excess=None
) -> Path:
    """Best feasible objective against the number of trials, for the tuner and random search; with
    no feasible trial, the least total relative violation so far (excess: one value per row of
    frame), so that a failed tune still shows how near it came."""
    if excess is not None and not (frame["status"] == "ok").any():
        return _violation_history(frame, excess, path, sampler)
    fig, ax = subplots(1, 1, figsize=(7, 4))
    for kind, style in (("tuner", "C0-"), ("random", "C1--")):
        f = frame[frame["study"] == kind]
        if len(f):
            n, best = _best_so_far(f, name)
            label = (
                f"tuner ({SAMPLER_WORDS.get(sampler, sampler)})" if kind == "tuner" else "random search, same budget"
            )
            if np.isnan(best).all():  # nothing to draw: say so rather than show an empty legend line
                label += ": no feasible trial"
            ax.step(n, best, style, where="post", label=label)
            ok = f["status"] == "ok"
            ax.plot(f["trial"][ok] + 1, f[name][ok], ".", color=style[:2], alpha=0.25, ms=4)
    if base_value is not None and math.isfinite(base_value):
        ax.axhline(base_value, color="k", ls=":", lw=1, label=base_label)
    tuner = frame[frame["study"] == "tuner"]
    feasible = tuner["trial"][tuner["status"] == "ok"]
    if len(feasible) and feasible.min() > 0:  # the trials before the first feasible one, shown as such
        ax.axvspan(0.5, feasible.min() + 0.5, color="0.85", zorder=0, label="tuner: no feasible trial yet")
    ax.set_xlabel("trials")
    ax.set_ylabel(f"best feasible {objective_words(name)}")
    ax.set_yscale("log")
    plain_log_ticks(ax.yaxis)
    ax.set_title("Optimisation history (dots: feasible trials)")
    ax.legend()
    return shared.save(fig, path)


def plain_log_ticks(axis) -> None:
    """A log axis labelled in plain numbers (1.5, 2, 3), minor ticks too when it spans under two
    decades: the default labels a short span '2x10^0' or not at all."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    plain = FuncFormatter(lambda v, _: f"{v:g}")
    lo, hi = axis.get_view_interval()
    axis.set_major_formatter(plain)
    if lo > 0 and hi / lo < 100:
        axis.set_minor_locator(LogLocator(subs=(2.0, 3.0, 5.0)))
        axis.set_minor_formatter(plain)
    else:
        axis.set_minor_formatter(NullFormatter())


def _violation_history(frame, excess, path: Path, sampler: str) -> Path:
    fig, ax = subplots(1, 1, figsize=(7, 4))
    for kind, style in (("tuner", "C0-"), ("random", "C1--")):
        rows = frame["study"] == kind
        if not rows.any():
            continue
        f = frame[rows].assign(excess=excess[rows]).sort_values("trial")
        values = f["excess"].to_numpy(dtype=float)
        least = np.fmin.accumulate(np.where(np.isfinite(values), values, np.inf))
        label = f"tuner ({SAMPLER_WORDS.get(sampler, sampler)})" if kind == "tuner" else "random search, same budget"
        ax.step(f["trial"] + 1, np.where(np.isfinite(least), least, np.nan), style, where="post", label=label)
        ax.plot(f["trial"] + 1, values, ".", color=style[:2], alpha=0.25, ms=4)
    ax.set_xlabel("trials")
    ax.set_ylabel("least total violation so far (relative to the limits)")
    ax.set_yscale("log")
    ax.set_title("No feasible trial: how near the search came (dots: every trial)")
    ax.legend()
    return shared.save(fig, path)


def pareto(
    frame, names: tuple[str, str], front: list[int], base: tuple[float, ...], base_label: str, limit, path: Path
) -> Path:
    """Every tuner trial in the plane of the two objectives, the feasible front, the base's point."""
    f = frame[frame["study"] == "tuner"]
    fig, ax = subplots(1, 1, figsize=(7, 5))
    for status, style in (("ok", "C0o"), ("infeasible", "C7x")):
        g = f[f["status"] == status]
        ax.plot(g[names[1]], g[names[0]], style, ms=4, alpha=0.6, label=f"{status} trials")
    g = f[f["trial"].isin(front)].sort_values(names[1])
    ax.plot(g[names[1]], g[names[0]], "C3-o", ms=5, label="feasible Pareto front")
    if all(math.isfinite(v) for v in base):
        ax.plot(base[1], base[0], "k*", ms=14, label=base_label)
    else:  # said on the axes: a legend entry would show a marker drawn nowhere
        ax.text(0.02, 0.02, f"{base_label}: a case diverged, no point", transform=ax.transAxes, fontsize=8)
    if limit is not None and "peak_abs_U" in names[1]:  # only a limit the spec constrains
        ax.axvline(limit, color="r", ls="--", lw=1, label=f"constraint: peak |U| <= {limit:g} V")
    ax.set_xlabel(objective_words(names[1]))
    ax.set_ylabel(objective_words(names[0]))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.legend()
    ax.set_title("Two objectives: every trial and the feasible front")
    return shared.save(fig, path)


def cases(spec, tuned: list[Any], base: list[Any], labels: tuple[str, str], folder: Path) -> list[Path]:
    """Paths of every case (tuned solid, base dashed) and each case's voltages with ±U_max."""
    fig, ax = subplots(1, 1, figsize=(7, 7))
    for j, (a, b) in enumerate(zip(tuned, base)):
        ax.plot(a.q[:, 0], a.q[:, 1], f"C{j % 10}-", lw=1.3, label=spec.cases[j].label if j < 10 else None)
        ax.plot(b.q[:, 0], b.q[:, 1], f"C{j % 10}--", lw=0.8, alpha=0.7)
        ax.plot(a.q[0, 0], a.q[0, 1], f"C{j % 10}o")
    seen: set[tuple[float, ...]] = set()
    for r in tuned:
        key = tuple(np.round(r.q_ref[:: max(1, len(r.q_ref) // 50), :2].ravel(), 6))
        if key not in seen:  # on top of the paths, dashed, so that the runs do not hide it
            ax.plot(r.q_ref[:, 0], r.q_ref[:, 1], "k--", lw=1.0, zorder=5, label=None if seen else "reference")
            seen.add(key)
    pts = np.vstack([r.q[:, :2] for r in tuned] + [r.q_ref[:, :2] for r in tuned])
    pts = pts[np.isfinite(pts).all(axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.1 * max(hi - lo) + 0.5
    ax.set_xlim(lo[0] - pad, hi[0] + pad)  # the tuned runs and the reference; a diverged base run leaves it
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    left = False
    for r in [*tuned, *base]:  # a run that leaves the view (a diverged base): marked where it does
        xy = r.q[:, :2]
        inside = np.isfinite(xy).all(axis=1) & (np.abs(xy - (lo + hi) / 2) <= (hi - lo) / 2 + pad).all(axis=1)
        if not inside.all() and inside.any():
            last = xy[np.flatnonzero(inside)[-1]]
            ax.plot(*last, "kx", ms=8, mew=2, zorder=6, label=None if left else "leaves the view (diverged)")
            left = True
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Paths: {labels[0]} (solid) and {labels[1]} (dashed); reference black dashed")
    ax.legend(fontsize=7, loc="best")
    paths = [shared.save(fig, folder / "cases_paths.png")]
    n = len(tuned)
    shown = min(n, 12)
    cols = min(3, shown)
    rows = math.ceil(shown / cols)
    fig, axes = subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), squeeze=False)
    for j in range(rows * cols):
        ax = axes[j // cols][j % cols]
        if j >= shown:
            ax.axis("off")
            continue
        a, b = tuned[j], base[j]
        u_max = a.scenario.motor.U_max
        for name, tuned_colour, base_colour in (("U1_raw", "C0", "C1"), ("U2_raw", "C2", "C3")):
            wheel = "U1 (left)" if name == "U1_raw" else "U2 (right)"
            ax.plot(a.t, a[name], color=tuned_colour, lw=0.8, label=f"{labels[0]} {wheel}")
            ax.plot(b.t, b[name], color=base_colour, ls="--", lw=0.6, alpha=0.7, label=f"{labels[1]} {wheel}")
        for s in (1, -1):
            ax.axhline(s * u_max, color="r", ls=":", lw=0.8, label="±U_max" if s == 1 else None)
        lim = 1.6 * u_max
        ax.set_ylim(-lim, lim)  # the base's peaks may run off it: said in the title
        beyond = [
            f"{lab} peaks at {peak:.3g} V, off the axis"
            for lab, r in zip(labels, (a, b))
            if (peak := float(np.nanmax(np.abs(np.concatenate([r["U1_raw"], r["U2_raw"]]))))) > lim
        ]
        ax.set_title("\n".join([spec.cases[j].label, *beyond]), fontsize=8)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("demanded U (V)")
        if j == 0:
            ax.legend(fontsize=7)
    paths.append(shared.save(fig, folder / "cases_voltages.png"))
    if all("mu_required" in r.columns for r in tuned):
        paths.append(_traction(spec, tuned, labels[0], folder / "cases_traction.png", shown))
    return paths


def _traction(spec, tuned: list[Any], label: str, path: Path, shown: int) -> Path:
    """Each case's max(|U1|, |U2|) against U_max beside mu_required against the ground's mu (the
    tuned gains): where the no-slip model holds."""
    fig, axes = subplots(shown, 2, figsize=(9, 1.9 * shown + 0.6), squeeze=False, sharex=True)
    fig.set_layout_engine("constrained")  # room for the suptitle above the first case's title
    for j in range(shown):
        r = tuned[j]
        left, right = axes[j]
        left.plot(r.t, np.maximum(np.abs(r["U1_raw"]), np.abs(r["U2_raw"])), "C0", lw=0.8)
        left.axhline(r.scenario.motor.U_max, color="r", ls="--", lw=0.8, label="U_max" if j == 0 else None)
        left.set_ylabel("max |U| demanded (V)", fontsize=7)
        right.semilogy(r.t, np.maximum(r["mu_required"], 1e-4), "C1", lw=0.8)
        right.axhline(r.scenario.ground.mu, color="r", ls="--", lw=0.8, label="ground mu" if j == 0 else None)
        right.set_ylabel("mu_required (-)", fontsize=7)
        left.set_title(spec.cases[j].label, fontsize=7)
        if j == 0:
            left.legend(fontsize=7)
            right.legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(f"{label}: voltage demand and the traction rolling without slip needs (output samples)", fontsize=9)
    return shared.save(fig, path)
