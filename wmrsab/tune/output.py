"""What a tune writes besides its journal: trials.parquet, best.toml and tune.md."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from wmrsab.folder import atomic_write
from wmrsab.result import INDEX_NAMES
from wmrsab.scenario import entries, non_default
from wmrsab.tune.judge import CASE_METRICS, DIVERGED_VALUE, Verdict, objective_names, objective_words
from wmrsab.tune.spec import TuneSpec
from wmrsab.tune.study import verdict_of


def trials_frame(spec: TuneSpec, studies: dict[str, Any], checks: dict[int, Any] | None = None):
    """One row per finished trial of every study: the searched fields, the objective(s), the
    constraint values (> 0: violated by that much), status, per-case metrics (`case<j>.<metric>`)
    and, for the re-run candidates, the verification."""
    import pandas as pd

    names = objective_names(spec)
    rows = []
    for kind, study in studies.items():
        for t in study.get_trials(deepcopy=False):
            if not t.state.is_finished():
                continue
            a = verdict_of(t)
            status = a.get("status", "failed") if t.state.name == "COMPLETE" else "failed"
            row: dict[str, Any] = {"study": kind, "trial": t.number, "status": status}
            row.update({s.name: t.params.get(s.name) for s in spec.search})
            objs = a.get("objectives", [None] * len(names))
            row.update({n: (math.nan if v is None else v) for n, v in zip(names, objs)})
            row.update({f"violation_{k}": v for k, v in a.get("violations", {}).items()})
            for j, case in enumerate(a.get("cases", [])):
                row.update({f"case{j}.{m}": case[m] for m in CASE_METRICS})
            if kind == "tuner" and checks and t.number in checks:
                c = checks[t.number]
                row["verified"] = c.reason
                row.update({f"refined_{n}": v for n, v in zip(names, c.refined.objectives)})
            rows.append(row)
    frame = pd.DataFrame(rows)
    if "verified" not in frame:
        frame["verified"] = None
    return frame


def write_trials(frame, out: Path) -> Path:
    path = out / "trials.parquet"
    tmp = out / f".trials.{__import__('os').getpid()}.parquet"
    frame.to_parquet(tmp, index=False)
    tmp.replace(path)
    return path


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(int(v)) if isinstance(v, int) else repr(float(v))


def best_toml(spec: TuneSpec, params: dict[str, Any], header: str) -> str:
    """A scenario file: the tuned fields and the base's own changes (not its start, which the cases set)."""
    sc = spec.candidate(params)
    tuned = {(s.field.section, s.field.key) for s in spec.search}
    sections = tuple(dict.fromkeys(e["section"] for e in entries() if e["section"]))
    keep = {tuple(name.split(".")) for name, _ in non_default(sc, sections)} | tuned
    keep -= {("initial", "q")} - tuned
    lines = [f"# {line}" for line in header.splitlines()] + [""]
    for section in sections:
        keys = [e["key"] for e in entries() if e["section"] == section and (section, e["key"]) in keep]
        if not keys:
            continue
        lines.append(f"[{section}]")
        for key in keys:
            note = "  # tuned" if (section, key) in tuned else "  # from the base"
            lines.append(f"{key} = {_toml_value(getattr(getattr(sc, section), key))}{note}")
        lines.append("")
    return "\n".join(lines)


def cell(v: Any, fmt: str = ".4g") -> str:
    """A number; '–' where it is undefined (None or NaN, e.g. an index of a diverged run)."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return format(v, fmt) if isinstance(v, (int, float)) else str(v)


def case_cells(case: dict[str, Any]) -> list[str]:
    """e1-e4, peak |U|, settling time and status of one case row ('–' for a diverged run's
    values, 'never' for a completed run that does not settle)."""
    ok = case["status"] == "ok"
    cells = [cell(case[k]) if ok else "–" for k in INDEX_NAMES]
    cells.append(cell(case["peak_abs_U"], ".3g") if ok else "–")
    cells.append(cell(case.get("peak_mu_required"), ".3g") if ok else "–")
    t = case["settling_time"]
    cells.append(("never" if math.isnan(t) else cell(t, ".3g")) if ok else "–")
    return [*cells, str(case["status"])]


def case_table(spec: TuneSpec, runs: dict[str, Verdict]) -> str:
    """Every case: e1-e4, peak |U|, the traction needed, and settling time of each named candidate
    (the peaks at every step; mu_required '–' on the MuJoCo plant, whose contacts slip instead)."""
    head = ["case", "gains", *INDEX_NAMES, "peak abs U (V)", "peak mu_required", "settling (s)", "status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for j, case in enumerate(spec.cases):
        for name, v in runs.items():
            lines.append("| " + " | ".join([case.label, name, *case_cells(v.cases[j])]) + " |")
    return "\n".join(lines)


# the unit of each constraint's value (its excess over the limit; <= 0 met)
CONSTRAINT_UNITS = {
    "peak_abs_U": "V", "mu_required": "mu", "time_above_mu": "s", "diverged": "cases", "settled_by": "s late",
    "unsettled": "cases", "period_margin": "control periods short", "delay_margin": "periods short",
}  # fmt: skip


def excess_head(name: str) -> str:
    """A constraint's column head: its name and the unit of its excess."""
    return f"{name} excess ({CONSTRAINT_UNITS.get(name, '-')})"


def violation_cell(v: float | None) -> str:
    """A constraint's value; the placeholder the sampler is told for a failed case said as such."""
    if v is not None and v >= DIVERGED_VALUE:
        return "diverged"
    return cell(v, ".3g")


def aggregate_table(spec: TuneSpec, runs: dict[str, Verdict]) -> str:
    """The objective(s) and each constraint's excess over its limit (in its unit; <= 0 met)."""
    names = objective_names(spec)
    keys = list(dict.fromkeys(k for v in runs.values() for k in v.violations))
    head = [
        "gains",
        *(objective_words(n) for n in names),
        *(excess_head(k) for k in keys),
        "status",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, v in runs.items():
        cells = [
            name,
            *(cell(x) for x in v.objectives),
            *(violation_cell(v.violations.get(k)) for k in keys),
            v.status,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write(path: Path, text: str) -> Path:
    atomic_write(path, text)
    return path
