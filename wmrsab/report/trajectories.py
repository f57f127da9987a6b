"""The report's section beyond the paper: all three controllers on a figure-eight and a waypoint path."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from wmrsab import figures
from wmrsab.compare.runs import ASGRC_START, run_comparison
from wmrsab.reference import feasibility
from wmrsab.report.output import index_table
from wmrsab.scenario import with_changes
from wmrsab.simulate import simulate

# the shapes run beyond the paper, from a start about 0.7 m off the reference's own start
SHAPES = {
    "figure-eight": ({"shape": "lemniscate"}, (-0.5, -0.5, 0.0)),
    "waypoint path": ({"shape": "waypoints"}, (-0.5, 0.5, 0.0)),
}


def _ratio(a: float | None, b: float | None) -> str:
    return "–" if a is None or b is None or b == 0 else f"{a / b:.3g}"


def section(out: Path, base: Any) -> str:
    """Runs, figures and the markdown section; `base` supplies robot, motor, gains and disturbance."""
    out.mkdir(parents=True, exist_ok=True)
    circle = simulate(with_changes(base, {"initial": {"q": ASGRC_START}}))
    intro = (
        "## Beyond the paper: other trajectories\n\n"
        "The same controllers, gains and disturbances on references the paper does not run (the figure-eight "
        "in closed form, a closed waypoint path as a C^4 spline; see docs/trajectories.md). The circle row "
        f"is the paper's circle from the near start {list(ASGRC_START)} for scale. ASMDAC and ASGRC run on the "
        "torque-input plant, as in Tables 5 and 7.\n"
    )
    text = [intro]
    for label, (ref, q0) in SHAPES.items():
        sc = with_changes(base, {"reference": ref, "initial": {"q": q0}})
        feas = feasibility(sc)
        prop = simulate(sc)
        am = run_comparison("asmdac", sc)
        ag = run_comparison("asgrc", sc)
        stem = label.replace(" ", "_")
        figures.comparison_figure(prop, am, "ASMDAC", ("e_p1", "e_p2", "e_p3"), out / f"{stem}_asmdac.png",
                                f"{label}: proposed vs ASMDAC")  # fmt: skip
        figures.comparison_figure(prop, ag, "ASGRC", ("e_p1", "e_p2", "e_p3"), out / f"{stem}_asgrc.png",
                                f"{label}: proposed vs ASGRC")  # fmt: skip
        rows: dict[str, Mapping[str, float | None]] = {
            "proposed": dict(prop.indices),
            "ASMDAC": am.indices,
            "ASGRC": ag.indices,
            "proposed, circle": dict(circle.indices),
        }
        e1, c1 = prop.indices.get("e1"), circle.indices.get("e1")
        e4, c4 = prop.indices.get("e4"), circle.indices.get("e4")
        d = prop.diagnostics()
        text.append(
            f"### {label} (start {list(q0)})\n\n"
            + index_table(rows)
            + f"\n\nStatus: proposed {prop.status}, ASMDAC {am.status}, ASGRC {ag.status}. The reference needs "
            f"v_ref {feas['min_v_ref']:.3g}..{feas['peak_v_ref']:.3g} m/s, |w_ref| up to {feas['peak_abs_w_ref']:.3g} "
            f"rad/s and, tracked exactly and undisturbed, up to {feas['peak_abs_U_needed']:.3g} V (U_max = "
            f"{feas['U_max']:g} V); the proposed law asked for up to {d['peak_abs_U']:.3g} V. Against the circle, the "
            f"proposed controller's e1 is {_ratio(e1, c1)} times and e4 (the task-velocity error) "
            f"{_ratio(e4, c4)} times the circle's (the starts differ, so this is a scale, not a ranking).\n\n"
            f"![{label} ASMDAC]({out.name}/{stem}_asmdac.png)\n![{label} ASGRC]({out.name}/{stem}_asgrc.png)\n"
        )
    return "\n".join(text)
