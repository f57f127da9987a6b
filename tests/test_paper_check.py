"""The paper beside the reproduction: the printed tables against the runs, the measurements behind
the claims on closed-form signals, status and exceeds_U_max semantics, and the report as written."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import wmrsab
from wmrsab.report import paper_check as PC

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.smoke
def test_ratio_cells_are_reproduced_over_printed():
    tables = {
        "table5": {"proposed": {"e1": 2.0, "e2": 1.0, "e3": 5e-5, "e4": None}, "ASMDAC": dict.fromkeys(PC.INDEX, 1.0)},
        "table7": {"proposed": dict.fromkeys(PC.INDEX, 1.0), "ASGRC": dict.fromkeys(PC.INDEX, 1.0)},
    }
    r = PC.ratios(tables)
    assert r["table5"]["proposed"]["e1"] == pytest.approx(2.0 / 1.972)
    assert r["table5"]["proposed"]["e3"] == pytest.approx(5e-5 / 0.000025)
    assert r["table5"]["proposed"]["e4"] is None and r["table5"]["ASMDAC"]["e3"] is None  # '-' or missing
    text = PC.printed_table(tables)
    assert "| Table 5 (main start, vs ASMDAC) | proposed | e1 | 1.972 | 2 | 1.01 |" in text


def test_settling_time_ripple_and_chattering_proxies_on_closed_forms():
    t = np.arange(0.0, 100.0, 0.01)
    decay = np.exp(-t / 10.0)
    # e1 = e^(-t/10) is within 0.01 from t = 10 ln 100 on; a constant error never settles
    assert PC.task_settling_time(t, decay, 0 * t, 0.01, 0.01) == pytest.approx(10 * math.log(100), abs=0.01)
    assert PC.task_settling_time(t, 0 * t, np.ones_like(t), 0.01, 0.01) == math.inf
    assert PC.task_settling_time(t, 0 * t, 0 * t, 0.01, 0.01) == 0.0
    peak, freq = PC.ripple(t, 0.01 * np.sin(2 * math.pi * 0.25 * t))
    assert peak == pytest.approx(0.01, rel=1e-3) and freq == pytest.approx(0.25, abs=0.05)
    u = 3.0 * np.sin(2 * math.pi * 0.2 * t) + 0.5 * np.sin(2 * math.pi * 20.0 * t)
    assert PC.high_frequency_rms(t, u) == pytest.approx(0.5 / math.sqrt(2), rel=1e-2)


class _Run:
    """A run whose true H is exactly Theta^T Y for a known Theta (the ideal eps is 0) plus a known eps."""

    def __init__(self, eps: float) -> None:
        self.scenario = wmrsab.paper_scenario()
        self.t = np.linspace(0, 100, 2001)
        rng = np.random.default_rng(3)
        self.cols = {f"{n}{i}": rng.normal(size=self.t.size) for n in ("z1_", "e", "edot") for i in (1, 2)}
        for i in (1, 2):
            Y = np.c_[np.ones_like(self.t), self.cols[f"z1_{i}"], self.cols[f"e{i}"], self.cols[f"edot{i}"]]
            self.cols[f"H{i}"] = Y @ np.array([1.0, -2.0, 0.5, 3.0]) + eps * np.sign(np.sin(self.t))
            self.cols[f"H_hat{i}"] = np.zeros_like(self.t)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.cols[name]


def test_the_ideal_theta_is_found_and_eps_compared_with_rho():
    exact = PC.approximation_error(_Run(0.0))
    assert exact["max_abs_eps1_run"] < 1e-10 and exact["assumption_45_holds"]
    rough = PC.approximation_error(_Run(0.5))
    assert rough["max_abs_eps2_second_half"] == pytest.approx(0.5, rel=0.3) and not rough["assumption_45_holds"]


def test_exceeding_u_max_is_a_flag_never_a_status():
    r = wmrsab.simulate(wmrsab.paper_scenario(ic=(4.0, -3.0, math.pi / 2)))
    d = r.diagnostics()
    assert r.status == "ok" and d["exceeds_U_max"] and d["peak_abs_U"] > d["U_max"] and d["time_above_U_max"] > 0
    clipped = wmrsab.simulate(wmrsab.paper_scenario(ic=(4.0, -3.0, math.pi / 2), simulation={"saturation": True}))
    c = clipped.diagnostics()
    assert c["peak_abs_U_applied"] == pytest.approx(40.0) and c["peak_abs_U"] > 40.0 and c["exceeds_U_max"]


def test_sweep_rows_keep_status_and_exceeds_apart(tmp_path):
    from wmrsab.sweep import execute
    from wmrsab.sweep.spec import from_dict

    spec = from_dict(
        {"base": {"simulation": {"T": 3.0}}, "grid": {"initial.q": [[4.0, -3.0, 1.5708], [2.0, 0.1, 1.5708]]}}, "s"
    )
    rows = execute(spec, tmp_path / "sw", workers=1)
    assert set(rows["status"]) == {"ok"} and rows["exceeds_U_max"].dtype == bool
    assert sorted(rows["exceeds_U_max"]) == [False, True]


@pytest.mark.first
@pytest.mark.slow(reason="a whole reproduce, its tune at 8 trials (the README's reproduce runs all 300)")
def test_reproduce_writes_printed_vs_reproduced_first_and_links_every_figure(tmp_path):
    out = tmp_path / "report"
    proc = subprocess.run(
        [sys.executable, "-m", "wmrsab.cli", "reproduce", "--out", str(out), "--tune-trials", "8"],
        cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    text = (out / "report.md").read_text()
    first = re.findall(r"^## (.*)$", text, flags=re.MULTILINE)[0]
    assert first == "The paper beside the reproduction"
    runs = json.loads((out / "compare" / "comparison.json").read_text())
    for tab, ctrls in PC.PRINTED.items():
        for ctrl, cells in ctrls.items():
            for k, printed in cells.items():
                rep = runs[tab][ctrl][k]
                row = re.search(
                    rf"^\| {re.escape(PC.TITLES[tab])} \| {ctrl} \| {k} \| ([^|]+) \| ([^|]+) \| ([^|]+) \|$",
                    text,
                    re.MULTILINE,
                )
                assert row, (tab, ctrl, k)
                got_printed, got_rep, got_ratio = (c.strip() for c in row.groups())
                assert got_rep == ("–" if rep is None else f"{rep:.6g}")
                if printed is not None and rep is not None:
                    assert float(got_printed) == printed and float(got_ratio) == pytest.approx(
                        rep / printed, rel=5e-3
                    )  # 3 digits
    assert "### Disturbance study" in text and "### The paper's claims, checked" in text
    assert "saturated" not in text
    for png in out.rglob("*.png"):
        assert str(png.relative_to(out)) in text, png
    # issue 21: the study ends with its conclusion, (45) is stated once and correctly, ASGRC's
    # response is judged by its task error, the printed (81) is not given digits
    assert (
        "**Conclusion.**" in text and "asmdac_kinematic" in text and "Tables 4 and 5 are therefore inconsistent" in text
    )
    assert "times the bound assumed in (45)" not in text and "it is not the quantity (45) bounds" in text
    (row,) = [ln for ln in text.splitlines() if ln.startswith('| "ASGRC has a faster response"')]
    assert "own task error" in row and "position error |(e_p1, e_p2)| falls" not in row
    assert "exactly as printed (see VERIFICATION.md): does not converge" in text
    # no lock files, no file names with spaces or brackets; one line per phase on a pipe
    assert not list(out.rglob(".lock"))
    assert not [p for p in out.rglob("*") if re.search(r"[\[\] ]", p.name)]
    phases = [ln for ln in proc.stderr.splitlines() if ln.startswith("reproduce: ")]
    assert len(phases) >= 10 and "reproduce: MuJoCo plant: four starts" in phases
    assert "(8 trials," in text  # the report says the tune's budget it ran with


def test_one_result_type_for_every_plant_and_controller():
    from wmrsab.compare import run_comparison
    from wmrsab.result import Result, Status

    sc = wmrsab.paper_scenario(simulation={"T": 2.0})
    runs = [wmrsab.simulate(sc), run_comparison("asmdac", sc), run_comparison("asgrc", sc)]
    for r in runs:
        assert type(r) is Result and r.status is Status.OK and r.status == "ok"
        frame = r.to_pandas()
        assert frame.index.name == "t" and len(frame) == len(r.t) and "e_p1" in frame.columns
        assert r.q.shape == (len(r.t), 3) and repr(r).startswith(f"<Result {r.controller} on {r.plant} plant: ok")
        e1 = r.indices["e1"]
        assert ("e1=–" if e1 is None else f"e1={e1:.4g}") in repr(r)
    assert runs[1].indices["e3"] is None and runs[1].controller == "ASMDAC" and runs[1].plant == "torque-input"
