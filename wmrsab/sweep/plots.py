"""Sweep figures: an index over two swept fields, basins of convergence, Monte Carlo spreads."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wmrsab import figures as shared  # the helpers every figure shares
from wmrsab.figures import subplots
from wmrsab.sweep.run import INDICES
from wmrsab.sweep.spec import Sweep


def _grid_axes(sweep: Sweep, frame) -> list[str]:
    """One plot axis per grid field with more than one value: its column, or for a field listed
    as whole vectors the position in its list ("initial.q#")."""
    cols = []
    for name, vals in sweep.grid:
        col = f"{name}#" if isinstance(vals[0], tuple) else name
        if col in frame.columns and frame[col].nunique() > 1:
            cols.append(col)
    return cols


COMPONENTS = {"initial.q": ("x(0)", "y(0)", "θ(0)"), "reference.q0": ("x_ref(0)", "y_ref(0)", "θ_ref(0)")}


def _label(col: str) -> str:
    """An axis label from the parameter table: the field's name (a component by its meaning) and unit."""
    from wmrsab.scenario import entry

    base = col.removesuffix("#")
    name, _, idx = base.partition("[")
    section, _, key = name.partition(".")
    try:
        e = entry(section, key)
    except KeyError:
        return base
    units = [u.strip() for u in e["unit"].split(",")]
    if idx:
        i = int(idx.rstrip("]"))
        label = COMPONENTS.get(name, tuple(f"{key}[{k}]" for k in range(e["shape"])))[i]
        unit = units[i] if len(units) > i else units[0]
    else:
        label, unit = key, e["unit"]
    if col.endswith("#"):
        return f"{label} [x, y, θ] as listed" if name in COMPONENTS else f"{label} (as listed)"
    return f"{label} ({unit})" if unit and unit != "-" else label


def _ticks(ax, axis: str, values) -> None:
    labels = [f"{v:.3g}" if isinstance(v, (int, float, np.floating)) else str(v) for v in values]
    rot = 45 if len(values) > 6 or max(len(x) for x in labels) > 6 else 0
    if axis == "x":
        ax.set_xticks(range(len(values)), labels, rotation=rot, ha="right" if rot else "center")
    else:
        ax.set_yticks(range(len(values)), labels)


def most_varying_index(frame) -> str:
    """The index with the largest relative spread across the runs (the default heat-map index)."""
    spread = {}
    for k in INDICES:
        v = frame[k].to_numpy(dtype=float)
        v = v[np.isfinite(v)]
        spread[k] = float(np.std(v) / abs(np.mean(v))) if len(v) > 1 and np.mean(v) else 0.0
    return max(spread, key=spread.__getitem__)


def heatmap(frame, fx: str, fy: str, index: str, path: Path, values: dict[str, list] | None = None) -> Path:
    """Mean of an index over every (fx, fy) cell (averaged over the other swept fields); a field
    listed as whole vectors is labelled by its vectors, not by their positions in the list."""
    table = frame.pivot_table(index=fy, columns=fx, values=index, aggfunc="mean")
    fig, ax = subplots(figsize=(6, 4.5))
    im = ax.imshow(np.log10(table.to_numpy(dtype=float)), origin="lower", aspect="auto", cmap="viridis")
    values = values or {}

    def shown(col: str, keys: list) -> list:
        if col in values:
            return ["[" + ", ".join(f"{x:.3g}" for x in values[col][int(k)]) + "]" for k in keys]
        return keys

    _ticks(ax, "x", shown(fx, list(table.columns)))
    _ticks(ax, "y", shown(fy, list(table.index)))
    above = frame.pivot_table(index=fy, columns=fx, values="exceeds_U_max", aggfunc="any").to_numpy(dtype=bool)
    for (i, j), v in np.ndenumerate(table.to_numpy(dtype=float)):
        ax.text(j, i, f"{v:.3g}" + ("*" if above[i, j] else ""), ha="center", va="center", fontsize=7, color="w")
    ax.set_xlabel(_label(fx))
    ax.set_ylabel(_label(fy))
    fig.colorbar(im, ax=ax, label=f"log10 {index}")
    note = "\n*: a run of the cell asks for more than U_max" if above.any() else ""
    ax.set_title(f"{index} over {_label(fx)} and {_label(fy)}{note}", fontsize=9)
    return shared.save(fig, path)


def _marker_size(cells, fx: str, fy: str) -> float:
    """A square marker about as wide as the grid's spacing on a 6-inch axes (points^2)."""
    n = max(cells[fx].nunique(), cells[fy].nunique(), 1)
    return float(min(900.0, (0.8 * 300.0 / n) ** 2))


def basin(frame, fx: str, fy: str, path: Path, base=None) -> Path:
    """Starts coloured by outcome, the worst case over the other swept fields at each start:
    settling time where every run settled, a cross where one did not settle by T, red where one
    diverged; a black ring where a run asked for more than U_max, and the reference path of base."""
    g = frame.assign(settled=frame["settling_time"].notna(), diverged=frame["status"] == "diverged")
    cells = g.groupby([fx, fy]).agg(
        settled=("settled", "all"), diverged=("diverged", "any"), worst=("settling_time", "max"), runs=("run", "size"),
        above=("exceeds_U_max", "any"),
    )  # fmt: skip
    cells = cells.reset_index()
    fig, ax = subplots(figsize=(6, 5.5))
    ok = cells["settled"] & ~cells["diverged"]
    bad = cells["diverged"]
    slow = ~ok & ~bad
    size = _marker_size(cells, fx, fy)
    sc = ax.scatter(cells.loc[ok, fx], cells.loc[ok, fy], c=cells.loc[ok, "worst"], cmap="viridis", marker="s", s=size)
    above = cells["above"]
    if above.any():
        u_max = f" = {base.motor.U_max:g} V" if base is not None else ""
        ax.scatter(cells.loc[above, fx], cells.loc[above, fy], marker="o", s=0.35 * size, facecolors="none",
                   edgecolors="k", linewidths=1.2, label=f"asks for more than U_max{u_max} (some run)", zorder=5)  # fmt: skip
    if base is not None:
        from wmrsab.reference import build, trajectory

        T = base.simulation.T
        q, _ = trajectory(base, build(base), T / 2000, 2000)
        ax.plot(q[:, 0], q[:, 1], "w--", lw=1.4, zorder=4)
        ax.plot(q[:, 0], q[:, 1], "k--", lw=0.8, zorder=4, label="reference path")
    if slow.any():
        ax.scatter(
            cells.loc[slow, fx],
            cells.loc[slow, fy],
            c="tab:orange",
            marker="x",
            s=0.5 * size,
            label="not settled by T (some run)",
        )
    if bad.any():
        ax.scatter(
            cells.loc[bad, fx], cells.loc[bad, fy], c="tab:red", marker="X", s=0.5 * size, label="diverged (some run)"
        )
    if ok.any():
        fig.colorbar(sc, ax=ax, label="settling time (s), worst run")
    ax.set_xlabel(_label(fx))
    ax.set_ylabel(_label(fy))
    if slow.any() or bad.any() or above.any() or base is not None:  # below the axes: covers no start
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    per = int(cells["runs"].max())
    ax.set_title("Basin of convergence over the starts" + (f" (worst of {per} runs per start)" if per > 1 else ""))
    return shared.save(fig, path)


INDEX_UNITS = {"e1": "m²", "e2": "rad²", "e3": "m² + rad²", "e4": "(m² + rad²)/s²"}  # of (77)-(80)


def distributions(frame, path: Path, kinds: tuple[str, ...] = ("monte_carlo",)) -> Path:
    """A histogram of each index over the sweep's completed runs."""
    from matplotlib.ticker import MaxNLocator

    fig, axes = subplots(1, len(INDICES), figsize=(13, 3.3))
    for ax, k in zip(axes, INDICES):
        vals = frame[k].to_numpy(dtype=float)
        ok = np.isfinite(vals)
        above = frame["exceeds_U_max"].to_numpy(dtype=bool) & ok
        edges = np.histogram_bin_edges(vals[ok], bins=20) if ok.any() else 20
        ax.hist(vals[ok], bins=edges, color="tab:blue", alpha=0.8, label="all runs")
        if above.any():
            ax.hist(vals[above], bins=edges, color="tab:red", alpha=0.6, label="runs asking for more than U_max")
        ax.set_xlabel(f"{k} ({INDEX_UNITS[k]})")
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4), useOffset=False)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("runs")
    if frame["exceeds_U_max"].any():
        axes[0].legend(fontsize=7)
    names: dict[tuple[str, ...], str] = {("monte_carlo",): "seeded Monte Carlo draws", ("grid",): "grid points"}
    what = names.get(kinds, "grid x Monte Carlo runs")
    fig.suptitle(f"Indices (77)-(80) over the {len(frame)} runs ({what})")
    return shared.save(fig, path)


def figures(sweep: Sweep, frame, out: Path, index: str | None = None) -> list[Path]:
    """The figures that apply to this sweep's shape; `index` is the heat map's (default: the one
    that varies most across the runs)."""
    files: list[Path] = []
    if frame.empty:
        return files
    if "monte_carlo" in sweep.kinds:
        files.append(distributions(frame, out / "distributions.png", tuple(sweep.kinds)))
    cols = _grid_axes(sweep, frame)
    starts = [c for c in ("initial.q[0]", "initial.q[1]") if c in cols]
    if len(starts) == 2:
        files.append(basin(frame, starts[0], starts[1], out / "basin.png", sweep.base))
    others = [c for c in cols if c not in starts]
    if len(others) >= 2:
        index = index or sweep.heatmap_index or most_varying_index(frame)
        listed = {f"{name}#": list(vals) for name, vals in sweep.grid if isinstance(vals[0], tuple)}
        files.append(heatmap(frame, others[0], others[1], index, out / f"heatmap_{index}.png", listed))
    return files
