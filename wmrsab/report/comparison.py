"""Tables 5 and 7, Figs 11 and 12: printed, written as JSON, and as a report section."""

from __future__ import annotations

import json
import math
from pathlib import Path

from wmrsab import figures
from wmrsab.compare.runs import Comparison
from wmrsab.report.output import index_table


def write(c: Comparison, out: Path) -> list[Path]:
    """comparison.json, fig11, fig12 under out/."""
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "comparison.json"]
    from wmrsab.report.paper_check import PRINTED, ratios

    t = c.tables()
    body = {
        **t,
        "status": c.statuses(),
        "printed": PRINTED,
        "ratio": ratios(t),
        "step_halving_relative_change": c.halving,
        "asmdac_printed_81": {
            "verdict": c.printed_81_verdict(),
            "indices": {
                k: (None if v is None or not math.isfinite(v) else v) for k, v in c.asmdac_printed.indices.items()
            },
        },
    }
    files[0].write_text(json.dumps(body, indent=1) + "\n")
    files.append(
        figures.comparison_figure(
            c.proposed_main,
            c.asmdac,
            "ASMDAC",
            ("e_p1", "e_p2", "e_p3"),
            out / "fig11_asmdac.png",
            "Proposed vs ASMDAC, q(0) = [-2, 5, 7π/4] (Fig 11)",
        )
    )
    files.append(
        figures.comparison_figure(
            c.proposed_near,
            c.asgrc,
            "ASGRC",
            ("e_p1", "e_p2", "e_p3"),
            out / "fig12_asgrc.png",
            "Proposed vs ASGRC, q(0) = [1, -1, π/2] (Fig 12)",
        )
    )
    return files


def section(c: Comparison, folder: str) -> str:
    """The report section; figure links relative to the report."""
    t = c.tables()
    h5 = ", ".join(f"{k} {v:.1e}" for k, v in c.halving["ASMDAC"].items())
    printed_81 = c.printed_81_verdict()
    h7 = ", ".join(f"{k} {v:.1e}" for k, v in c.halving["ASGRC"].items())
    return (
        "## Comparisons (Tables 5 and 7, Figs 11 and 12)\n\n"
        "The proposed controller runs on the motor plant (voltages (63) applied to the armatures). "
        "ASMDAC and ASGRC command wheel torques and neglect the actuators, so they run on the **torque-input "
        "plant**: the same robot, friction (70) and chassis disturbance tau_d (74), without motor electrics and "
        "rotors; the voltage disturbance tau_v (75) has no counterpart there. '–' marks an index the paper "
        "does not define for that controller. Both comparison controllers are integrated by classical RK4; the "
        "relative change of each index when their step is halved is given below each table.\n\n"
        "### Table 5: proposed vs ASMDAC, q(0) = [-2, 5, 7π/4]\n\n"
        + index_table({"proposed": t["table5"]["proposed"], "ASMDAC": t["table5"]["ASMDAC"]}, "controller")
        + f"\n\nASMDAC step halving: {h5}. ASMDAC with the feedforward of (81) exactly as printed "
        f"(see VERIFICATION.md): {printed_81}.\n\n"
        f"![fig 11]({folder}/fig11_asmdac.png)\n\n"
        "### Table 7: proposed vs ASGRC, q(0) = [1, -1, π/2]\n\n"
        + index_table({"proposed": t["table7"]["proposed"], "ASGRC": t["table7"]["ASGRC"]}, "controller")
        + f"\n\nASGRC step halving: {h7}. ASGRC has no kinematic law: it tracks the reference robot in the task "
        "coordinates h = [h1, theta] (e = h - h_ref, h_ref = [v_ref t, theta_ref(t)]), so a start beside the circle "
        "leaves a lasting offset of the path while e and ė converge.\n\n"
        f"![fig 12]({folder}/fig12_asgrc.png)\n"
    )
