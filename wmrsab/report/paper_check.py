"""The paper beside the reproduction: printed Tables 5 and 7, the disturbance study, the claims of
Section 4 checked by measurement, and the approximation assumption (45) behind (66).

The printed numbers are data from the paper (Tables 5 and 7); nothing here tunes a default toward
them: every reproduced number comes from a run made here.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab.report.output import index_cell
from wmrsab.result import INDEX_NAMES

INDEX = INDEX_NAMES
# Tables 5 and 7 as printed; None where the paper prints "-"
PRINTED: dict[str, dict[str, dict[str, float | None]]] = {
    "table5": {
        "proposed": {"e1": 1.972, "e2": 1.454, "e3": 0.000025, "e4": 0.00012},
        "ASMDAC": {"e1": 1.991, "e2": 1.557, "e3": None, "e4": 0.00155},
    },
    "table7": {
        "proposed": {"e1": 0.07944, "e2": 0.02353, "e3": 0.000023, "e4": 0.00095},
        "ASGRC": {"e1": None, "e2": None, "e3": 0.012754, "e4": 0.00822},
    },
}
TITLES = {"table5": "Table 5 (main start, vs ASMDAC)", "table7": "Table 7 (start [1, -1, π/2], vs ASGRC)"}
SCALES = (0.0, *np.logspace(-3, 0, 11).tolist())  # the disturbance study: 12 scalings of (74)-(75)
AGREE = 0.10  # a reproduced value "reproduces" a printed one within 10 %


def ratios(tables: dict) -> dict:
    """reproduced / printed for every cell of Tables 5 and 7 (None where either is '-')."""
    out: dict = {}
    for tab, rows in PRINTED.items():
        out[tab] = {}
        for ctrl, cells in rows.items():
            rep = tables[tab][ctrl]
            out[tab][ctrl] = {
                k: (None if v is None or rep.get(k) is None or v == 0 else rep[k] / v) for k, v in cells.items()
            }
    return out


def printed_table(tables: dict) -> str:
    """Markdown: printed, reproduced and their ratio for every cell of Tables 5 and 7."""
    r = ratios(tables)
    lines = [
        "| table | controller | index | printed | reproduced | reproduced / printed |",
        "|---|---|---|---|---|---|",
    ]
    for tab, rows in PRINTED.items():
        for ctrl, cells in rows.items():
            for k in INDEX:
                ratio = r[tab][ctrl][k]
                lines.append(
                    f"| {TITLES[tab]} | {ctrl} | {k} | {index_cell(cells[k])} | {index_cell(tables[tab][ctrl].get(k))} "
                    f"| {'–' if ratio is None else f'{ratio:.3g}'} |"
                )
    return "\n".join(lines)


def scaled(sc: Any, s: float) -> Any:
    """The scenario with the disturbance amplitudes a1, b1, a2, b2 of (74)-(75) scaled by s."""
    from wmrsab.scenario import undisturbed

    return undisturbed(sc, s)


def disturbance_study(base: Any, progress=None) -> list[dict[str, Any]]:
    """Both table scenarios, all three controllers, at every scaling s: one row per run."""
    from wmrsab.compare.runs import ASGRC_START, run_comparison
    from wmrsab.scenario import with_changes
    from wmrsab.simulate import simulate

    rows = []
    near = with_changes(base, {"initial": {"q": ASGRC_START}})
    for k, s in enumerate(SCALES):
        if progress:
            progress(k, len(SCALES))
        for tab, sc, other in (("table5", base, "asmdac"), ("table7", near, "asgrc")):
            sc_s = scaled(sc, s)
            prop = simulate(sc_s)
            comp = run_comparison(other, sc_s)
            rows.append({"s": s, "table": tab, "controller": "proposed", **prop.indices, "status": prop.status})
            idx = {key: comp.indices.get(key) for key in INDEX}
            rows.append({"s": s, "table": tab, "controller": other.upper(), **idx, "status": comp.status})
    return rows


def _fmt_s(s: float) -> str:
    return "0" if s == 0 else f"{s:.3g}"


def study_findings(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """For every printed cell: the scalings s at which the run is within 10 % of it, and the closest."""
    out = []
    for tab, ctrls in PRINTED.items():
        for ctrl, cells in ctrls.items():
            for k, printed in cells.items():
                if printed is None:
                    continue
                runs = [r for r in rows if r["table"] == tab and r["controller"] == ctrl and r[k] is not None]
                ratio = [(r["s"], r[k] / printed) for r in runs if r[k] is not None and math.isfinite(r[k])]
                hits = [s for s, q in ratio if abs(q - 1) <= AGREE]
                s_best, q_best = min(ratio, key=lambda sq: abs(math.log(abs(sq[1]))) if sq[1] else math.inf)
                out.append(
                    {
                        "table": tab,
                        "controller": ctrl,
                        "index": k,
                        "printed": printed,
                        "ratios": dict(ratio),
                        "within_10_percent_at": hits,
                        "closest_s": s_best,
                        "closest_ratio": q_best,
                        "ratio_range": (min(q for _, q in ratio), max(q for _, q in ratio)),
                    }
                )
    return out


COLOURS = {"proposed": "C0", "ASMDAC": "C1", "ASGRC": "C2"}


def study_figure(rows: list[dict[str, Any]], path: Path) -> Path:
    from matplotlib.ticker import LogFormatterSciNotation, LogLocator, NullFormatter

    from wmrsab.figures import subplots
    from wmrsab.sweep.plots import INDEX_UNITS

    fig, axes = subplots(2, 4, figsize=(15, 7.5))
    handles: dict[str, Any] = {}
    for i, tab in enumerate(PRINTED):
        for j, k in enumerate(INDEX):
            ax = axes[i, j]
            for ctrl, printed in PRINTED[tab].items():
                pts = [(r["s"], r[k]) for r in rows if r["table"] == tab and r["controller"] == ctrl]
                pts = [(x, y) for x, y in pts if y is not None and math.isfinite(y)]
                colour = COLOURS[ctrl]  # the same controller, the same colour in every panel
                # s = 0 has no place on a log axis: a dotted level in the controller's colour
                for _, y in (p for p in pts if p[0] == 0):
                    zero = ax.axhline(y, color=colour, ls=":", lw=1.2, label=f"{ctrl} at s = 0")
                    handles.setdefault(zero.get_label(), zero)
                pts = [p for p in pts if p[0] > 0]
                if not pts:
                    continue
                (line,) = ax.plot(*zip(*pts), "o-", ms=3, lw=1, color=colour, label=f"{ctrl} (runs)")
                handles.setdefault(line.get_label(), line)
                if printed[k] is not None:
                    ref = ax.axhline(printed[k], color=colour, ls="--", lw=1, label=f"{ctrl} printed")
                    handles.setdefault(ref.get_label(), ref)
            ax.set_xscale("log")
            ax.xaxis.set_major_locator(LogLocator(numticks=4))
            ax.xaxis.set_minor_formatter(NullFormatter())
            lo, hi = (float(v) for v in ax.dataLim.intervaly)
            if lo > 0 and hi / lo > 10:  # log only where the values span more than a decade
                ax.set_yscale("log")
                # a span of under two decades gets a few minor labels too (2, 5), not a bare axis
                ax.yaxis.set_minor_formatter(LogFormatterSciNotation(labelOnlyBase=False, minor_thresholds=(2, 0.5)))
            ax.set_title(f"{TITLES[tab].split(' (')[0]}: {k}", fontsize=10)
            ax.set_ylabel(f"{k} ({INDEX_UNITS[k]})")
            ax.set_xlabel("disturbance scale s")
            ax.grid(alpha=0.3, which="both")
    fig.suptitle(
        "Indices (77)-(80) against the disturbance amplitudes of (74)-(75) scaled by s "
        "(s = 1: the documented defaults; dotted: the undisturbed run, s = 0)",
        fontsize=11,
    )
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=len(handles), fontsize=8)
    fig.tight_layout(rect=(0, 0.05, 1, 0.96))
    return _save_laid_out(fig, path)


def _save_laid_out(fig, path: Path) -> Path:
    """Save a figure whose layout is already set (a figure legend below the panels)."""
    fig.savefig(path, dpi=110)
    return path


def study_text(findings: list[dict[str, Any]]) -> str:
    lines = [
        "| table | controller | index | printed | s within 10 % of it | closest: s, reproduced / printed | range of reproduced / printed over s |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in findings:
        hits = ", ".join(_fmt_s(s) for s in f["within_10_percent_at"]) or "none"
        lo, hi = f["ratio_range"]
        lines.append(
            f"| {TITLES[f['table']].split(' (')[0]} | {f['controller']} | {f['index']} | {index_cell(f['printed'])} | {hits} "
            f"| {_fmt_s(f['closest_s'])}: {f['closest_ratio']:.3g} | {lo:.3g} .. {hi:.3g} |"
        )
    return "\n".join(lines)


# ------------------------------------------------------------------ claims


TASK_FLOOR = (1e-3, 1e-3)  # m, rad: the narrowest band of a task error's settling time
STEADY_WINDOW = 20.0  # s: the end of the run whose ripple sets the band ...
STEADY_MARGIN = 1.2  # ... widened by this factor


def steady_band(r: Any) -> tuple[float, float]:
    """The band a run's task error (e1, e2) ends in: STEADY_MARGIN times its largest magnitude over
    the last STEADY_WINDOW seconds, at least TASK_FLOOR."""
    late = r.t >= r.t[-1] - STEADY_WINDOW
    b1, b2 = (STEADY_MARGIN * float(np.max(np.abs(r[n][late]))) for n in ("e1", "e2"))
    return max(b1, TASK_FLOOR[0]), max(b2, TASK_FLOOR[1])


def task_settling_time(t: np.ndarray, e1: np.ndarray, e2: np.ndarray, band1: float, band2: float) -> float:
    """The time from which on |e1| <= band1 and |e2| <= band2 for the rest of the run (inf: never)."""
    outside = np.flatnonzero((np.abs(e1) > band1) | (np.abs(e2) > band2))
    if not len(outside):
        return 0.0
    return math.inf if outside[-1] == len(t) - 1 else float(t[outside[-1] + 1])


def ripple(t: np.ndarray, x: np.ndarray, last: float = 20.0) -> tuple[float, float]:
    """Peak |x| over the last `last` seconds and the frequency (Hz) of its largest Fourier component."""
    sel = t >= t[-1] - last
    seg = x[sel] - np.mean(x[sel])
    spec = np.abs(np.fft.rfft(seg))
    freqs = np.fft.rfftfreq(len(seg), d=float(t[1] - t[0]))
    return float(np.max(np.abs(x[sel]))), float(freqs[1:][np.argmax(spec[1:])]) if len(spec) > 1 else 0.0


def high_frequency_rms(t: np.ndarray, u: np.ndarray, above_hz: float = 5.0, since: float = 50.0) -> float:
    """The RMS (same unit as u) of the part of u above `above_hz` after t = since: a chattering proxy."""
    sel = t >= since
    seg = u[sel] - np.mean(u[sel])
    spec = np.fft.rfft(seg)
    freqs = np.fft.rfftfreq(len(seg), d=float(t[1] - t[0]))
    spec[freqs <= above_hz] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(spec, n=len(seg)) ** 2)))


def _holds(ok: bool) -> str:
    return "holds" if ok else "does not hold"


def claims(base: Any, study: list[dict[str, Any]], starts: dict[str, Any]) -> list[dict[str, str]]:
    """One row per claim of Section 4: the measurement, the numbers, and holds / does not hold at
    the default disturbance (s = 1) and without it (s = 0)."""
    from wmrsab.compare.runs import ASGRC_START, run_comparison
    from wmrsab.scenario import with_changes
    from wmrsab.simulate import simulate

    def idx(s, tab, ctrl):
        (row,) = [r for r in study if r["s"] == s and r["table"] == tab and r["controller"] == ctrl]
        return row

    out = []
    for tab, other, keys in (("table5", "ASMDAC", ("e1", "e2", "e4")), ("table7", "ASGRC", ("e3", "e4"))):
        for k in keys:
            cells, verdicts = [], []
            for s in (1.0, 0.0):
                a, b = idx(s, tab, "proposed")[k], idx(s, tab, other)[k]
                cells.append(f"s = {_fmt_s(s)}: {a:.3g} vs {b:.3g}")
                verdicts.append(_holds(a < b))
            out.append(
                {
                    "claim": f"the proposed controller has a smaller {k} than {other} ({TITLES[tab].split(' (')[0]})",
                    "measurement": f"{k} of (77)-(80), proposed vs {other}",
                    "numbers": "; ".join(cells),
                    "default": verdicts[0],
                    "s0": verdicts[1],
                }
            )
    near = with_changes(base, {"initial": {"q": ASGRC_START}})
    cells, verdicts = [], []
    for s in (1.0, 0.0):
        sc = scaled(near, s)
        p, g = simulate(sc), run_comparison("asgrc", sc)
        tp, tg = (task_settling_time(x.t, x["e1"], x["e2"], *steady_band(x)) for x in (p, g))
        bp, bg = steady_band(p), steady_band(g)
        cells.append(
            f"s = {_fmt_s(s)}: ASGRC {tg:.3g} s (band {bg[0]:.2g} m, {bg[1]:.2g} rad), "
            f"proposed {tp:.3g} s (band {bp[0]:.2g} m, {bp[1]:.2g} rad)"
        )
        verdicts.append(_holds(tg < tp))
    out.append(
        {
            "claim": '"ASGRC has a faster response" (Table 7, Fig 12)',
            "measurement": "settling time of each controller's own task error e = (e1, e2) (ASGRC: h - h_ref, which it "
            "controls; proposed: h - h_d): from when on |e1| and |e2| stay within their steady band for the rest of "
            f"the run (the band: {STEADY_MARGIN:g} times the largest |e_i| over the last {STEADY_WINDOW:g} s, at least "
            f"{TASK_FLOOR[0]:g} m / {TASK_FLOOR[1]:g} rad; inf = never). The position error is not used: in this "
            "reading ASGRC never reduces it (it tracks h, not the path)",
            "numbers": "; ".join(cells),
            "default": verdicts[0],
            "s0": verdicts[1],
        }
    )
    cells, verdicts = [], []
    sim = base.simulation
    step = sim.h_max if sim.integrator == "adaptive" else sim.h
    fine = {"simulation": {"sample": step}}  # every (largest) step: chattering is visible up to 1/(2 step)
    hf_cells, hf_verdicts, th_cells, th_verdicts = [], [], [], []
    for s in (1.0, 0.0):
        r = simulate(scaled(with_changes(base, fine), s))
        peaks = [ripple(r.t, r[n]) for n in ("e1", "e2", "edot1", "edot2")]
        worst = max(p for p, _ in peaks)
        freq = peaks[0][1]
        cells.append(
            f"s = {_fmt_s(s)}: max |e|, |ė| over the last 20 s = {worst:.2g}, at {freq:.3g} Hz "
            f"(disturbance {base.disturbance.w / (2 * math.pi):.3g} Hz)"
        )
        verdicts.append(_holds(worst < 1e-4))
        hf = max(high_frequency_rms(r.t, r[n]) for n in ("U1", "U2"))
        tv = max(float(np.sum(np.abs(np.diff(r[n][r.t >= 50])))) / (r.t[-1] - 50) for n in ("U1", "U2"))
        hf_cells.append(f"s = {_fmt_s(s)}: RMS of U above 5 Hz {hf:.3g} V, total variation {tv:.3g} V/s (t > 50 s)")
        hf_verdicts.append(_holds(hf < 0.1))
        norm = np.maximum(r["thetahat_norm1"], r["thetahat_norm2"])
        q3, q4 = norm[(r.t >= 50) & (r.t < 75)].max(), norm[r.t >= 75].max()
        th_cells.append(f"s = {_fmt_s(s)}: max |Θ̂| {q3:.3g} over [50, 75) s, {q4:.3g} over [75, 100] s")
        th_verdicts.append(_holds(q4 <= 1.05 * q3))
    out.append(
        {
            "claim": "e and ė converge to zero asymptotically (Fig 6)",
            "measurement": "largest |e_i|, |ė_i| over the last 20 s (holds below 1e-4) and the frequency of e_1's ripple",
            "numbers": "; ".join(cells),
            "default": verdicts[0],
            "s0": verdicts[1],
        }
    )
    out.append(
        {
            "claim": '"smooth and chattering-free" control signals (Fig 7)',
            "measurement": "RMS of U1, U2 above 5 Hz, sampled every step (holds below 0.1 V), and their total variation",
            "numbers": "; ".join(hf_cells),
            "default": hf_verdicts[0],
            "s0": hf_verdicts[1],
        }
    )
    settled = [k for k, r in starts.items() if _settled(r)]
    over = [k for k, r in starts.items() if r.diagnostics()["exceeds_U_max"]]
    peak = max(r.diagnostics()["peak_abs_U"] for r in starts.values())
    out.append(
        {
            "claim": 'all six starts of (76) tracked "without readjusting the control parameters" (Fig 8)',
            "measurement": "final position error < 5 cm and heading error (mod 2π) < 0.05 rad; demand against U_max",
            "numbers": f"{len(settled)}/{len(starts)} settle; {len(over)}/{len(starts)} ask for more than U_max "
            f"(up to {peak:.3g} V)",
            "default": _holds(len(settled) == len(starts)) + (" (only beyond U_max)" if over else ""),
            "s0": "not run",
        }
    )
    out.append(
        {
            "claim": "Θ̂ stays bounded (proof of (66))",
            "measurement": "max |Θ̂_i| over the last quarter no more than 5 % above the third quarter",
            "numbers": "; ".join(th_cells),
            "default": th_verdicts[0],
            "s0": th_verdicts[1],
        }
    )
    return out


def _settled(r: Any) -> bool:
    if r.status != "ok":
        return False
    pos = math.hypot(r["e_p1"][-1], r["e_p2"][-1])
    head = abs(math.remainder(float(r["e_p3"][-1]), 2 * math.pi))
    return pos < 0.05 and head < 0.05


def claims_table(rows: list[dict[str, str]]) -> str:
    lines = [
        "| claim | measurement | numbers | default disturbance | s = 0 |",
        "|---|---|---|---|---|",
    ]

    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    lines += [
        "| " + " | ".join(cell(r[k]) for k in ("claim", "measurement", "numbers", "default", "s0")) + " |" for r in rows
    ]
    return "\n".join(lines)


# ------------------------------------------------------------------ the assumption behind (66)


def _regressor(r: Any, i: int) -> np.ndarray:
    """Y of (43) for channel i along the run, with the scenario's Taylor orders and expansion points."""
    g = r.scenario.gains
    z1, z2, z3 = r[f"z1_{i}"], r[f"e{i}"], r[f"edot{i}"]
    e0, de0 = g.e0[i - 1], g.edot0[i - 1]
    cols = [np.ones_like(z1)]
    for order, base in zip((g.m1, g.m2, g.m3), (z1 - e0 * r.t, z2 - e0, z3 - de0)):
        cols += [base**p for p in range(1, order + 1)]
    return np.column_stack(cols)


def ideal_eps(r: Any, i: int, sel: np.ndarray | None = None) -> np.ndarray:
    """eps = H - Theta^T Y along the run for the ideal constant Theta of (45): the least-squares
    Theta of the true H on Y over the samples `sel` (all by default)."""
    Y, H = _regressor(r, i), r[f"H{i}"]
    sel = np.ones_like(r.t, bool) if sel is None else sel
    theta, *_ = np.linalg.lstsq(Y[sel], H[sel], rcond=None)
    return H - Y @ theta


def approximation_error(r: Any) -> dict[str, Any]:
    """|eps| = |H - Theta^T Y| for the *ideal* constant Theta (least squares of H on Y over the run,
    and over its second half), against rho (45); |H - Ĥ| mixes that with the estimation error."""
    g = r.scenario.gains
    out: dict[str, Any] = {"rho": list(g.rho)}
    for i in (1, 2):
        for label, sel in (("run", np.ones_like(r.t, bool)), ("second_half", r.t >= r.t[-1] / 2)):
            eps = ideal_eps(r, i, sel)[sel]
            out[f"max_abs_eps{i}_{label}"] = float(np.max(np.abs(eps)))
        out[f"max_abs_H_minus_Hhat{i}_second_half"] = float(
            np.max(np.abs((r[f"H{i}"] - r[f"H_hat{i}"])[r.t >= r.t[-1] / 2]))
        )
    worst = max(out[f"max_abs_eps{i}_second_half"] / g.rho[i - 1] for i in (1, 2))
    out["worst_eps_over_rho_second_half"] = worst
    out["assumption_45_holds"] = bool(worst <= 1.0)
    return out


def approximation_figure(r: Any, path: Path) -> Path:
    """|eps| of (45) for the ideal Theta (fitted over the run) against rho, per channel, with
    |H - Ĥ| for contrast: the quantity (45) bounds is eps, not H - Ĥ."""
    from wmrsab import figures
    from wmrsab.figures import subplots

    rho = r.scenario.gains.rho
    fig, axes = subplots(2, 1, figsize=(7, 5), sharex=True)
    for i, ax in enumerate(axes, start=1):
        ax.semilogy(r.t, np.maximum(np.abs(ideal_eps(r, i)), 1e-12), lw=1, label="|eps|, ideal Theta (bounded by (45))")
        ax.semilogy(r.t, np.maximum(np.abs(r[f"H{i}"] - r[f"H_hat{i}"]), 1e-12), lw=0.8, alpha=0.7,
                    label="|H - Ĥ| (adds the estimation error)")  # fmt: skip
        ax.axhline(rho[i - 1], color="r", ls="--", lw=1, label=f"rho_{i} = {rho[i - 1]:g}")
        ax.set_ylabel(f"channel {i} (V)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("The approximation error of (45) against its assumed bound rho", fontsize=10)
    return figures.save(fig, path)


def _hit_range(hits: list[float]) -> str:
    if not hits:
        return "at none of the scalings run"
    if hits == list(SCALES[: len(hits)]):
        return "for every s" if len(hits) == len(SCALES) else f"for s <= {_fmt_s(hits[-1])} only"
    return "at s = " + ", ".join(_fmt_s(s) for s in hits)


def study_summary(findings: list[dict[str, Any]]) -> str:
    """The finding about the paper, one bullet per printed cell, from the runs."""
    lines = []
    for f in findings:
        lines.append(
            f"- {TITLES[f['table']].split(' (')[0]}, {f['controller']} {f['index']} (printed {index_cell(f['printed'])}): "
            f"reproduced within 10 % {_hit_range(f['within_10_percent_at'])}; at the documented defaults (s = 1) "
            f"the run gives {index_cell(f['printed'] * _ratio_at(f, 1.0))} ({_ratio_at(f, 1.0):.3g} times the printed value)."
        )
    return "\n".join(lines)


def kinematic_asmdac(base: Any) -> dict[str, Any]:
    """ASMDAC's kinematic law (82)-(84) alone, with perfect velocity tracking, on the main start: its
    e1, e2 at Table 4's k_d, and the k_d at which its e1 equals the printed one (bisection). No
    dynamics enter, so no dynamic controller under (82)-(84) that tracks eta2 changes these."""
    from wmrsab.compare.runs import run_comparison
    from wmrsab.scenario import undisturbed, with_changes

    calm = undisturbed(base)  # the disturbances act on the plant, which this loop does not have

    def e1_at(k_d: float) -> float:
        return float(run_comparison("asmdac_kinematic", with_changes(calm, {"asmdac": {"k_d": k_d}})).indices["e1"])

    table_kd = float(base.asmdac.k_d)
    at_table = run_comparison("asmdac_kinematic", calm).indices
    printed = PRINTED["table5"]["ASMDAC"]["e1"]
    assert printed is not None
    lo, hi = table_kd, 4 * table_kd  # e1 falls as k_d grows over this range (measured)
    matched: float | None = None
    if e1_at(hi) < printed < e1_at(lo):
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if e1_at(mid) > printed else (lo, mid)
        matched = 0.5 * (lo + hi)
    return {
        "k_d": table_kd,
        "e1": at_table["e1"],
        "e2": at_table["e2"],
        "printed_e1": printed,
        "k_d_for_printed": matched,
    }


def study_conclusion(findings: list[dict[str, Any]], kinematic: dict[str, Any]) -> str:
    """What the study says about the paper's amplitudes, and why ASMDAC's e1 is off at every s."""

    def name(f: dict[str, Any]) -> str:
        return f"{TITLES[f['table']].split(' (')[0]} {f['index']}"

    close = [f for f in findings if f["controller"] == "proposed" and f["index"] in ("e3", "e4")]
    hit = [f for f in close if abs(f["closest_ratio"] - 1) <= AGREE]
    miss = [f for f in close if f not in hit]
    parts = [
        (
            f"**Conclusion.** Of the proposed controller's printed e3 and e4, the indices the disturbance drives, "
            f"{len(hit)} of {len(close)} are reproduced within 10 % at some scaling"
        )
    ]
    if hit:
        cells = "; ".join(
            f"{name(f)} at s = {_fmt_s(f['closest_s'])} ({f['closest_ratio']:.3g} times the print)" for f in hit
        )
        s_hit = [f["closest_s"] for f in hit]
        parts.append(
            f": {cells}. The paper's disturbances would then be about {_fmt_s(min(s_hit))}"
            + (f"..{_fmt_s(max(s_hit))}" if max(s_hit) > min(s_hit) else "")
            + " times the amplitudes documented here (docs/modelling.md), far below 'a quarter of the "
            "maximum' read as these defaults"
        )
    if miss:
        parts.append(
            "; "
            + "; ".join(
                f"{name(f)} is not (closest: {f['closest_ratio']:.3g} times the print at s = {_fmt_s(f['closest_s'])})"
                for f in miss
            )
        )
    (am,) = [f for f in findings if f["controller"] == "ASMDAC" and f["index"] == "e1"]
    lo, hi = am["ratio_range"]
    spread = f"{lo:.3g}" if f"{lo:.3g}" == f"{hi:.3g}" else f"{lo:.3g}..{hi:.3g}"
    kd = kinematic["k_d_for_printed"]
    kd_text = (
        f"k_d = {kd:.3g} gives the printed {kinematic['printed_e1']:g}"
        if kd is not None
        else "no k_d between Table 4's and 4 times it gives the printed value"
    )
    parts.append(
        f". ASMDAC's e1 is {spread} times the printed value at every s, so the disturbance does not explain it. "
        f"ASMDAC's kinematic law (82)-(84) alone, with the robot moving at (v, w) = eta2 exactly (no dynamics; the "
        f"generated loop `asmdac_kinematic`), gives e1 = {kinematic['e1']:.3g} at Table 4's k_d = {kinematic['k_d']:g}, "
        f"whatever the dynamics under it; {kd_text}. Tables 4 and 5 are therefore inconsistent with each other: the "
        "printed ASMDAC e1 needs a larger k_d than Table 4 lists."
    )
    return "".join(parts)


def _ratio_at(f: dict[str, Any], s: float) -> float:
    return f["ratios"][s]


def actuator_rows(runs: dict[str, Any]) -> str:
    """Peak |U| demanded and applied, peak armature current and time above U_max for named runs, and
    the traction the no-slip model needs (peak mu_required, time above the ground's mu): every peak
    the largest at any integrator step, not at the output samples."""
    head = (
        "| run | status | peak \\|U\\| demanded (V) | peak \\|U\\| applied (V) | peak \\|I\\| (A) | U_max (V) | "
        "time above U_max (s) | peak mu_required | time above mu (s) | a wheel would lift (s) |"
    )
    lines = [head, "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in runs.items():
        d = r.diagnostics()
        mu = (
            f"{d['peak_mu_required']:.3g} | {d['time_above_mu']:.3g} | {d['time_wheel_lift']:.3g}"
            if "peak_mu_required" in d
            else "– | – | –"
        )
        lines.append(
            f"| {name} | {r.status} | {d['peak_abs_U']:.4g} | {d['peak_abs_U_applied']:.4g} | {d['peak_abs_I']:.4g} | "
            f"{d['U_max']:g} | {d['time_above_U_max']:.3g} | {mu} |"
        )
    return "\n".join(lines)


def standstill_traction(sc: Any) -> dict[str, float]:
    """At rest on level ground: each wheel's normal force (the lever rule of derive/traction.py),
    the current and the voltage (no back EMF) whose torque the ground can just hold at mu."""
    rb, m, g = sc.robot, sc.motor, sc.ground
    N = (rb.m_c * g.g * (1 - rb.d / rb.x_castor)) / 2
    current = g.mu * N * rb.r_w / (m.K_m / m.r_g)
    return {"N": N, "current": current, "voltage": m.R_m * current, "ratio": m.U_max / (m.R_m * current)}


def _when_above(runs: dict[str, Any], mu: float) -> str:
    """When the runs need more than mu, read at the output samples (the dense time above is in the table)."""
    last = [float(r.t[r["mu_required"] > mu].max()) for r in runs.values() if np.any(r["mu_required"] > mu)]
    if not last:
        return "No output sample is above mu (the excess falls between samples)."
    return f"The last output sample above mu is at t = {max(last):.3g} s over all these runs."


def traction_text(runs: dict[str, Any], mu: float) -> str:
    """Where the paper's own runs leave the no-slip model (27), from their dense traction figures."""
    left = {k: r.diagnostics() for k, r in runs.items()}
    left = {k: d for k, d in left.items() if d.get("exceeds_mu")}
    if not left:
        return f"Every run stays within the ground's mu = {mu:g}: the no-slip model holds throughout.\n"
    longest = max(left, key=lambda k: left[k]["time_above_mu"])
    sc = next(iter(runs.values())).scenario
    st = standstill_traction(sc)
    return (
        f"{len(left)} of {len(runs)} runs need more friction than the ground's mu = {mu:g} (ground.mu): rolling without "
        "slip (27) asks for it, a real robot's wheels would slip there, and the analytic plant is then a model of a "
        f"robot that does not exist. The longest is {longest}: {left[longest]['time_above_mu']:.3g} s above mu, "
        f"peak mu_required {left[longest]['peak_mu_required']:.3g}. {_when_above(runs, mu)} That is the start, where "
        f"the law's first voltages drive the motors from rest: at standstill {st['voltage']:.3g} V already gives the "
        f"{st['current']:.3g} A whose torque the {st['N']:.3g} N on a wheel holds at mu = {mu:g} "
        f"(K_m / r_g = {sc.motor.K_m / sc.motor.r_g:.3g} N m/A, r_w = {sc.robot.r_w:g} m), and U_max = "
        f"{sc.motor.U_max:g} V gives {st['ratio']:.3g} times that. The MuJoCo section shows the same robot "
        "slipping there.\n"
    )
