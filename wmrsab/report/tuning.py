"""The report's section "Gains within the actuator limit": a tune on the six starts of (76) with
U_max = 40 V and saturation on, beside Table 3's gains (examples/tune-actuator-limit.toml is the
same spec as a file; a test keeps the two equal)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab.result import INDEX_NAMES
from wmrsab.scenario import PAPER_STARTS_76
from wmrsab.tune.output import case_cells

GAINS = {  # bounds: a decade or more around Table 3 on each side
    "gains.k1": (0.05, 5.0),
    "gains.k2": (0.05, 5.0),
    "gains.k3": (1.0, 300.0),
    "gains.gamma": (10.0, 5000.0),
    "gains.rho": (0.001, 1.0),
    "gains.ka": (0.01, 2.0),
    "gains.kb": (0.5, 50.0),
    "gains.kc": (0.5, 50.0),
}
SPEC: dict[str, Any] = {
    "base": {"simulation": {"saturation": True}},
    "cases": {"starts": "paper-76"},
    "search": {k: {"low": lo, "high": hi, "log": True} for k, (lo, hi) in GAINS.items()},
    "objective": {"minimize": ["e1"], "aggregate": "mean"},
    "constraints": {"peak_abs_U": "U_max", "diverged": False, "settled_by": 100.0},
    "tune": {"trials": 300, "batch": 24, "seed": 0},
}


def spec(variant: str = "derived"):
    from wmrsab.tune import from_dict

    data = {**SPEC, "base": {"simulation": {**SPEC["base"]["simulation"], "variant": variant}}}
    return from_dict(data, "the report's tune (examples/tune-actuator-limit.toml)")


def _row(start: str, gains: str, case: dict[str, Any]) -> str:
    return "| " + " | ".join([start, gains, *case_cells(case)]) + " |"


def section(out: Path, paper_starts: dict[str, Any], variant: str = "derived") -> str:
    """Run (or resume) the tune into out/ and return the markdown section. paper_starts: the
    report's Results of the six starts with Table 3's gains and saturation off (as the paper)."""
    from wmrsab.sweep.run import row_of
    from wmrsab.tune import NoFeasibleCandidate, run

    tuned_spec = spec(variant)
    try:
        outcome = run(tuned_spec, out)
    except NoFeasibleCandidate as exc:
        return f"## Gains within the actuator limit\n\nThe tune found no candidate to report: {exc}.\n"
    best, base = outcome.best, outcome.base
    assert best is not None and best.params is not None  # run() raises NoFeasibleCandidate otherwise
    u_max = tuned_spec.base.motor.U_max
    tuned = best.refined.cases
    paper = [row_of(0, r) for r in paper_starts.values()]
    head = (
        "| start | gains | "
        + " | ".join(INDEX_NAMES)
        + " | peak abs U (V) | peak mu_required | settling (s) | status |"
    )
    lines = [head, "|" + "---|" * 10]
    for j, q in enumerate(PAPER_STARTS_76):
        label = "[" + ", ".join(f"{v:.3g}" for v in q) + "]"
        lines.append(_row(label, "tuned, saturation on", tuned[j]))
        lines.append(_row("", "Table 3, saturation on", base.cases[j]))
        lines.append(_row("", "Table 3, saturation off (paper)", paper[j]))
    both = [k for k, p in enumerate(paper) if p["status"] == "ok" and tuned[k]["status"] == "ok"]
    e1_ratio = np.mean([tuned[k]["e1"] / paper[k]["e1"] for k in both]) if both else math.nan
    settle_t = np.mean([tuned[k]["settling_time"] for k in both]) if both else math.nan
    settle_p = np.nanmean([paper[k]["settling_time"] for k in both]) if both else math.nan
    peak_p = max(p["peak_abs_U"] for p in paper)
    diverged_clipped = sum(c["status"] != "ok" for c in base.cases)
    params = ", ".join(f"{k.split('.')[1]} = {v:.4g}" for k, v in best.params.items())
    text = [
        "## Gains within the actuator limit\n",
        (
            f"Table 3's gains ask for up to {peak_p:.3g} V from the {u_max:g} V drive of Table 2 on the six starts "
            f"of (76); with saturation on, {diverged_clipped} of the six diverge. `wmrsab tune` searched the eight "
            f"gains ({outcome.spec.trials} trials, TPE, seed {outcome.spec.seed}; bounds in `tune/tune.md`) for the "
            "lowest mean e1 over the six starts with the default disturbance and saturation on, subject to: every "
            f"start settled by T, none diverged, peak demanded |U| <= {u_max:g} V. Best (trial {best.number}): "
            f"{params}.\n"
        ),
        "\n".join(lines) + "\n",
        (
            f"The tuned rows are the re-run one refinement finer (objective moved {max(best.change):.2%}). "
            f"{sum(math.isfinite(c['settling_time']) for c in tuned)} of the six settle, "
            f"{sum(c['status'] != 'ok' for c in tuned)} diverge, and the peak demand is "
            f"{max(c['peak_abs_U'] for c in tuned):.3g} V.\n"
        ),
        f"**What the tighter voltage costs**: on the {len(both)} starts where Table 3's gains (unclipped, as in the "
        f"paper) complete, the tuned e1 is on average {e1_ratio:.3g} times theirs, and the robot settles after "
        f"{settle_t:.3g} s instead of {settle_p:.3g} s (means over those starts); e2, e3 and e4 are "
        + ", ".join(f"{_mean_ratio(tuned, paper, both, k):.3g}" for k in ("e2", "e3", "e4"))
        + " times theirs.\n",
        _random_text(outcome),
        "![tuned paths](tune/cases_paths.png)\n![tuned voltages](tune/cases_voltages.png)\n![history](tune/history.png)\n",
        "On the MuJoCo plant from the main start (`tune/tune.md`): " + _mujoco_line(outcome.mujoco) + "\n",
    ]
    return "\n".join(text)


def _mean_ratio(tuned, paper, both, key) -> float:
    return float(np.mean([tuned[k][key] / paper[k][key] for k in both])) if both else math.nan


def _random_text(outcome) -> str:
    f = outcome.frame
    rnd = f[f["study"] == "random"]
    tpe = f[f["study"] == "tuner"]
    if not len(rnd):
        return ""
    n_ok = int((rnd["status"] == "ok").sum())
    best = outcome.random_best
    rnd_best = f"best {best:.4g}" if math.isfinite(best) else "none"
    return (
        f"Random search with the same budget found {n_ok} feasible candidates of {len(rnd)} ({rnd_best}); "
        f"the tuner {int((tpe['status'] == 'ok').sum())} (best {outcome.best.objectives[0]:.4g}).\n"
    )


def _mujoco_line(text: str) -> str:
    """The verification's sentence on the MuJoCo plant (its first line)."""
    return text.strip().splitlines()[0] if text.strip() else "see tune/tune.md"
