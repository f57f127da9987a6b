"""The report's robustness section: two small built-in sweeps (starts; plant uncertainty)."""

from __future__ import annotations

from pathlib import Path

from wmrsab.sweep import plots as sweep_plots
from wmrsab.sweep.run import INDICES, execute
from wmrsab.sweep.spec import from_dict

STARTS = [-6.0, -3.0, 0.0, 3.0, 6.0]
BASIN = {"grid": {"initial.q[0]": STARTS, "initial.q[1]": STARTS, "initial.q[2]": [0.0, 3.141592653589793]}}
UNCERTAINTY = {
    "monte_carlo": {
        "runs": 40,
        "seed": 2026,
        "fields": {
            f: {"percent": 20}
            for f in ("robot.m_c", "robot.I_w", "robot.d", "motor.R_m", "motor.L_m", "motor.K_m", "motor.K_b")
        },
    }
}


def section(out: Path, base_changes: dict) -> str:
    """Run both sweeps into out/ (resumable) and return the markdown section."""
    lines = ["## Robustness (built-in sweeps)\n\n"]
    basin = from_dict({"base": base_changes, **BASIN}, "built-in basin sweep")
    rows = execute(basin, out / "basin")
    sweep_plots.figures(basin, rows, out / "basin")
    settled = rows["settling_time"].notna()
    lines.append(
        f"**Starts**: x0, y0 in {STARTS} m, heading 0 or π, {len(rows)} runs. "
        f"{int(settled.sum())} settle (posture error below 5 cm / 0.05 rad for good) by T; "
        f"{int((rows['status'] == 'diverged').sum())} diverge; the median settling time is {rows['settling_time'].median():.3g} s "
        f"and the longest {rows['settling_time'].max():.3g} s; {int(rows['exceeds_U_max'].sum())} runs ask for more than U_max.\n\n"
        "![basin](robustness/basin/basin.png)\n"
    )
    mc = from_dict({"base": base_changes, **UNCERTAINTY}, "built-in uncertainty sweep")
    rows = execute(mc, out / "uncertainty")
    sweep_plots.figures(mc, rows, out / "uncertainty")
    lines.append(
        f"\n**Plant uncertainty**: {len(rows)} seeded draws, each of m_c, I_w, d, R_m, L_m, K_m, K_b uniform within ±20 % "
        "of Table 1/2 on the plant; the controller (which uses no model parameters) is unchanged.\n\n"
        "| index | min | median | max |\n|---|---|---|---|\n"
        + "\n".join(f"| {k} | {rows[k].min():.6g} | {rows[k].median():.6g} | {rows[k].max():.6g} |" for k in INDICES)
        + f"\n\nStatus counts: {rows['status'].value_counts().to_dict()}.\n\n![distributions](robustness/uncertainty/distributions.png)\n"
    )
    return "".join(lines)
