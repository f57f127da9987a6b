"""Sweep figures: an index over two swept fields, basins of convergence, Monte Carlo spreads."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from wmrsab.plots import _save
from wmrsab.sweep import INDICES
from wmrsab.sweep_spec import Sweep


def _grid_axes(sweep: Sweep, frame) -> list[str]:
    """One plot axis per grid field with more than one value: its column, or for a field listed
    as whole vectors the position in its list ("initial.q#")."""
    cols = []
    for name, vals in sweep.grid:
        col = f"{name}#" if isinstance(vals[0], tuple) else name
        if col in frame.columns and frame[col].nunique() > 1:
            cols.append(col)
    return cols


def _label(col: str) -> str:
    return f"{col[:-1]} (position in its list)" if col.endswith("#") else col


def heatmap(frame, fx: str, fy: str, index: str, path: Path) -> Path:
    """Mean of an index over every (fx, fy) cell (averaged over the other swept fields)."""
    table = frame.pivot_table(index=fy, columns=fx, values=index, aggfunc="mean")
    fig, ax = plt.subplots(figsize=(6, 4.5))
    im = ax.imshow(np.log10(table.to_numpy(dtype=float)), origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(table.columns)), [f"{v:.3g}" for v in table.columns])
    ax.set_yticks(range(len(table.index)), [f"{v:.3g}" for v in table.index])
    for (i, j), v in np.ndenumerate(table.to_numpy(dtype=float)):
        ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=7, color="w")
    ax.set_xlabel(_label(fx))
    ax.set_ylabel(_label(fy))
    fig.colorbar(im, ax=ax, label=f"log10 {index}")
    ax.set_title(f"{index} over {fx} and {fy}")
    return _save(fig, path)


def basin(frame, fx: str, fy: str, path: Path) -> Path:
    """Starts coloured by outcome, the worst case over the other swept fields at each start:
    settling time where every run settled, a cross where one did not settle by T, red where one diverged."""
    g = frame.assign(settled=frame["settling_time"].notna(), diverged=frame["status"] == "diverged")
    cells = g.groupby([fx, fy]).agg(
        settled=("settled", "all"), diverged=("diverged", "any"), worst=("settling_time", "max"), runs=("run", "size")
    )
    cells = cells.reset_index()
    fig, ax = plt.subplots(figsize=(6, 5.5))
    ok = cells["settled"] & ~cells["diverged"]
    bad = cells["diverged"]
    slow = ~ok & ~bad
    sc = ax.scatter(cells.loc[ok, fx], cells.loc[ok, fy], c=cells.loc[ok, "worst"], cmap="viridis", marker="s", s=70)
    ax.scatter(
        cells.loc[slow, fx], cells.loc[slow, fy], c="tab:orange", marker="x", s=70, label="not settled by T (some run)"
    )
    ax.scatter(cells.loc[bad, fx], cells.loc[bad, fy], c="tab:red", marker="X", s=70, label="diverged (some run)")
    fig.colorbar(sc, ax=ax, label="settling time (s), worst run")
    ax.set_xlabel(fx)
    ax.set_ylabel(fy)
    ax.legend(fontsize=8, loc="upper right")
    per = int(cells["runs"].max())
    ax.set_title("Basin of convergence over the starts" + (f" (worst of {per} runs per start)" if per > 1 else ""))
    return _save(fig, path)


def distributions(frame, path: Path) -> Path:
    fig, axes = plt.subplots(1, len(INDICES), figsize=(12, 3))
    for ax, k in zip(axes, INDICES):
        vals = frame[k].to_numpy(dtype=float)
        ax.hist(vals[np.isfinite(vals)], bins=20, color="tab:blue", alpha=0.8)
        ax.set_xlabel(k)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("runs")
    fig.suptitle("Indices under Monte Carlo uncertainty")
    return _save(fig, path)


def figures(sweep: Sweep, frame, out: Path) -> list[Path]:
    """The figures that apply to this sweep's shape."""
    files: list[Path] = []
    if frame.empty:
        return files
    if "monte_carlo" in sweep.kinds:
        files.append(distributions(frame, out / "distributions.png"))
    cols = _grid_axes(sweep, frame)
    starts = [c for c in ("initial.q[0]", "initial.q[1]") if c in cols]
    if len(starts) == 2:
        files.append(basin(frame, starts[0], starts[1], out / "basin.png"))
    others = [c for c in cols if c not in starts]
    if len(others) >= 2:
        files.append(heatmap(frame, others[0], others[1], "e1", out / "heatmap_e1.png"))
    return files
