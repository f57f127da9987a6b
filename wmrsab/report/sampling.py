"""The report's section "How slow can the controller run?": the discrete controller of
derive/sampled.py on the analytic plant, from 0.1 ms to 50 ms, from the main start and the six of
(76), with exact states and with a sensed robot (encoders and a noisy pose)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from wmrsab import figures
from wmrsab.scenario import PAPER_STARTS_76, with_changes
from wmrsab.sweep.run import INDICES, execute
from wmrsab.sweep.spec import from_dict

PERIODS = (1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2.5e-2, 5e-2)  # s: each divides the 50 ms sample
# a 1024-line quadrature encoder on the motor (4096 counts) through the 20:1 gear of Table 2, and a
# pose sensor of 5 mm and 0.3 degrees: a plausible robot, stated here and in the report
SENSED: dict[str, Any] = {"counts": 81920, "noise_pose": [0.005, 0.005, 0.005], "seed": 7}
KINDS = {"exact states": {}, "encoders and pose noise": SENSED}


def starts_of(base: Any) -> list[list[float]]:
    return [list(base.initial.q), *(list(q) for q in PAPER_STARTS_76)]


def study(out: Path, base: Any, base_changes: dict) -> dict[str, Any]:
    """Both sweeps (resumable, into out/) and the continuous runs they are set beside."""
    from wmrsab.simulate import simulate

    starts = starts_of(base)
    rows = {}
    for kind, sensor in KINDS.items():
        # the sensor keys act on a sampled controller only: the base carries a period (the grid sets each)
        changes = {**base_changes, "controller": {**base_changes.get("controller", {}), "period": PERIODS[0], **sensor}}
        spec = from_dict(
            {"base": changes, "grid": {"controller.period": list(PERIODS), "initial.q": starts}},
            f"built-in sampling sweep ({kind})",
        )
        rows[kind] = execute(spec, out / kind.split()[0])
    continuous = {i: simulate(with_changes(base, {"initial": {"q": q}})).indices for i, q in enumerate(starts)}
    return {"rows": rows, "continuous": continuous, "starts": starts}


def _start_of(rows: pd.DataFrame, starts: list[list[float]]) -> pd.Series:
    """The index in starts of each row's initial posture."""
    keys = [tuple(round(v, 9) for v in q) for q in starts]
    cols = [f"initial.q[{i}]" for i in range(3)]  # a sweep row spells a vector field out by component
    return rows[cols].apply(lambda r: keys.index(tuple(round(v, 9) for v in r)), axis=1)


def all_six_settle(rows: pd.DataFrame, starts: list[list[float]]) -> list[float]:
    """The periods at which every one of the six starts of (76) settles."""
    six = rows[_start_of(rows, starts) > 0]
    ok = six.groupby("controller.period")["settling_time"].apply(lambda s: bool(s.notna().all()))
    return [float(p) for p in sorted(ok.index) if ok[p]]


def _chatter(rows: pd.DataFrame, starts: list[list[float]]) -> list[tuple[float, float]]:
    main = rows[(_start_of(rows, starts) == 0) & (rows["status"] == "ok")].sort_values("controller.period")
    return [(float(p), float(c)) for p, c in zip(main["controller.period"], main["chatter_rms"])][::3]


def figure(s: dict[str, Any], path: Path, U_max: float) -> Path:
    """e1-e4, peak |U| and chattering of the main start against the period; the continuous run as a
    line; and how many of the six starts settle."""
    fig, axes = figures.subplots(2, 4, figsize=(15, 6.5))
    panels = [*INDICES, "peak_abs_U", "chatter_rms", "settled"]
    labels = {
        "e1": "e1 (77)", "e2": "e2 (78)", "e3": "e3 (79)", "e4": "e4 (80)", "peak_abs_U": "peak |U| demanded (V)",
        "chatter_rms": "RMS of U above 5 Hz (V)", "settled": "starts of (76) settled (of 6)",
    }  # fmt: skip
    for ax, name in zip(axes.flat, panels):
        for n_series, ((kind, rows), style) in enumerate(zip(s["rows"].items(), ("-o", "--s"))):
            which = _start_of(rows, s["starts"])
            if name == "settled":
                y = rows[which > 0].groupby("controller.period")["settling_time"].apply(lambda v: int(v.notna().sum()))
                ax.plot(y.index * 1e3, y.values, style, ms=4, label=kind)
                continue
            main = rows[which == 0].sort_values("controller.period")
            ok = main[main["status"] == "ok"]  # a diverged run's demand is the blow-up's, not the law's
            ax.plot(ok["controller.period"] * 1e3, ok[name], style, ms=4, label=kind)
            gone = main[main["status"] != "ok"]
            if len(gone):  # near the top of the panel, whatever its scale; one row per series
                ax.plot(gone["controller.period"] * 1e3, [0.95 - 0.08 * n_series] * len(gone), "x+"[n_series % 2],
                        color=f"C{3 + n_series}", ms=7, mew=1.5, transform=ax.get_xaxis_transform(),
                        label=f"diverged: {kind}" if name == "e1" else None)  # fmt: skip
        if name in INDICES:
            ax.axhline(s["continuous"][0][name], color="k", lw=0.8, ls=":", label="continuous law")
        if name == "peak_abs_U":
            figures.draw_limit(ax, U_max, f"U_max = {U_max:g} V")
        values = [y for line in ax.get_lines() for y in np.asarray(line.get_ydata(), float)
                  if line.get_transform() == ax.transData and np.isfinite(y)]  # fmt: skip
        if name != "settled" and values and min(values) > 0 and max(values) / min(values) > 10:
            ax.set_yscale("log")  # they span decades across the periods (e3, e4 squashed to 0 on a linear axis)
        ax.set_xscale("log")
        ax.set_xlabel("control period T_c (ms)")
        ax.set_ylabel(labels[name])
        ax.grid(alpha=0.3)
    by_name: dict[str, Any] = {}  # every panel's labelled lines once (U_max is drawn on one panel only)
    for ax in axes.flat:
        for handle, name in zip(*ax.get_legend_handles_labels()):
            by_name.setdefault(name, handle)
    axes.flat[-1].axis("off")
    axes.flat[-1].legend(list(by_name.values()), list(by_name), loc="center", fontsize=9, title="main start")
    fig.suptitle(
        "The discrete controller against its period: main start (indices, |U|, chattering); six starts of (76)"
    )
    return figures.save(fig, path)


def section(s: dict[str, Any], folder: str, U_max: float) -> str:
    starts = s["starts"]
    lines = [
        "## How slow can the controller run?\n\n",
        (
            "The controller as a robot runs it (`[controller] period`, derived in `derive/sampled.py`): every T_c it reads "
            "the pose and speeds, returns U and advances its integrators (h_d, z1, Θ̂, the odometry arc) by forward Euler, "
            "and U is held until the next update (zero-order hold). Periods from 0.1 ms to 50 ms, from the main start and "
            "the six of (76), with exact states and with a sensed robot: "
            f"{SENSED['counts']} encoder counts per wheel revolution (a 1024-line quadrature encoder on the motor through "
            "the 20:1 gear), wheel speeds from the count differences over each period, and a pose sensor with Gaussian "
            f"noise σ = {SENSED['noise_pose'][0] * 1e3:g} mm, {SENSED['noise_pose'][1] * 1e3:g} mm, "
            f"{SENSED['noise_pose'][2]:g} rad (seed {SENSED['seed']}). The controller reads no current, so current-sensor "
            "noise has nothing to act on. Chattering is the RMS of U above 5 Hz (two first-order high-pass filters) over "
            "the second half of the run.\n\n"
        ),
    ]
    for kind, rows in s["rows"].items():
        which = _start_of(rows, starts)
        main = rows[which == 0].sort_values("controller.period")
        lines.append(
            f"**{kind}**, main start (continuous law: "
            + ", ".join(f"{k} {s['continuous'][0][k]:.4g}" for k in INDICES)
            + "):\n\n"
        )
        lines.append(
            "| T_c (ms) | status | e1 | e2 | e3 | e4 | peak \\|U\\| (V) | chattering (V) | six starts settled |\n"
        )
        lines.append("|---|---|---|---|---|---|---|---|---|\n")
        six = rows[which > 0].groupby("controller.period")["settling_time"].apply(lambda v: int(v.notna().sum()))
        for _, r in main.iterrows():
            cells = " | ".join("–" if not np.isfinite(r[k]) else f"{r[k]:.4g}" for k in INDICES)
            chat = "–" if not np.isfinite(r["chatter_rms"]) else f"{r['chatter_rms']:.3g}"
            lines.append(
                f"| {r['controller.period'] * 1e3:g} | {r['status']} | {cells} | {r['peak_abs_U']:.3g} | {chat} "
                f"| {six[r['controller.period']]} |\n"
            )
        settle = all_six_settle(rows, starts)
        lines.append(
            f"\nAll six starts of (76) settle at T_c = {', '.join(f'{p * 1e3:g}' for p in settle)} ms; the largest "
            f"such period is **{max(settle) * 1e3:g} ms**.\n\n"
            if settle
            else "\nAt no period tried do all six starts settle.\n\n"
        )
    exact = s["rows"]["exact states"]
    main = exact[_start_of(exact, starts) == 0].sort_values("controller.period")
    fine = main.iloc[0]
    chat = main["chatter_rms"].dropna()
    grows = chat[chat > 2 * fine["chatter_rms"]]
    lines.append(
        "Chattering: "
        + (
            f"the RMS of U above 5 Hz stays at {fine['chatter_rms']:.2g} V (what the 1 rad/s disturbance (75) leaves "
            "through the filters) at every period that converges: the sign term of (63) does not chatter visibly "
            "at these gains."
            if grows.empty
            else f"the RMS of U above 5 Hz first exceeds twice its 0.1 ms value ({fine['chatter_rms']:.2g} V) at "
            f"T_c = {grows.index.size and main.loc[grows.index[0], 'controller.period'] * 1e3:g} ms."
        )
        + " With the sensed robot the chattering is the sensors': the encoder's speed quantum 2π/(counts T_c) grows "
        "as the period shrinks, and the law's gains turn it into voltage (RMS "
        + ", ".join(f"{v:.3g} V at {p * 1e3:g} ms" for p, v in _chatter(s["rows"]["encoders and pose noise"], starts))
        + ").\n\n"
        f"![sampling]({folder}/sampling.png)\n"
    )
    return "".join(lines)
