"""The report's local bound beside the simulated edge (issue 36): the bisection locates each edge
to 10 %, the bound predicts the edge of the smoothed loop from a small start, and the section and
figure show both."""

import math

import wmrsab
from wmrsab.report import sampling_edge as E


def test_the_edges_are_bracketed_to_10_percent_and_the_bound_predicts_the_small_starts(tmp_path):
    base = wmrsab.paper_scenario()
    s = E.study(base, [list(base.initial.q)])
    rows = list(s["edges"].values())
    assert len(rows) == 3
    for e in rows:
        assert math.isfinite(e["lo"]) and e["lo"] < e["hi"] <= E.EDGE_RATIO * e["lo"] * (1 + 1e-12)
    smooth = s["edges"][E.SMOOTH_ROW]
    assert 0.9 * smooth["bound"] < smooth["lo"] < smooth["bound"] < 1.1 * smooth["hi"]  # measured 0.97-1.02
    main = rows[2]
    assert main["hi"] < s["bound"] and main["failed"]["status"] == "diverged"  # the transient, below the bound
    text = E.section(s, "sampling")
    assert f"{s['bound'] * 1e3:.4g} ms" in text and f"| {main['lo'] * 1e3:.4g} |" in text
    assert E.figure(s, tmp_path / "edge.png").stat().st_size > 10_000
