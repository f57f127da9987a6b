"""`nox -s export`, its long part: the exported step held for hours (issue 32, item 3).

The paper scenario at T_c (1 ms by default, the hardest for float: the more steps, the more
rounding) is run for HOURS of simulated time three ways on the analytic plant: the built-in
controller, and the export's C in double and in single precision (software in the loop: the
compiled driver calls the export's wmrsab_step on its own state, as firmware does). The indices
(77)-(80) over the last tenth of the run say whether the controller still holds there: each is the
driver's own trapezoid over every update, of a run to T less that of the same run to 0.9 T (the
same updates: a run is deterministic), so no output sampling blurs it. The closed loop amplifies
rounding over hours, so the simulation is also run from a start one ulp apart: how far that moves
each index is the most any build that rounds otherwise can be asked. Exit 1 when the single build
moves an index by more than 1 % against the double build, or the double build by more than 10
times that sensitivity (or 1e-9, whichever is larger) against the simulation.

    python benchmarks/export_hours.py [--hours 8] [--period 0.001] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import wmrsab
from wmrsab.export import export
from wmrsab.result import INDEX_NAMES

SINGLE_WITHIN = 0.01  # of the double build's last-tenth indices
DOUBLE_WITHIN = 1e-9  # of the simulation's, at least
SENSITIVITY_MARGIN = 10.0  # times the simulation's own change from a start one ulp apart


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=8.0)
    ap.add_argument("--period", type=float, default=0.001)
    ap.add_argument("--out", type=Path, default=None, help="where the exports and hours.json go (a temporary folder)")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="wmrsab-hours-"))
    T = 3600.0 * args.hours
    short = wmrsab.paper_scenario(controller={"period": args.period}, simulation={"T": 20.0})
    folders = {p: out / f"export-{p}" for p in ("double", "single")}
    for precision, folder in folders.items():
        if not (folder / "wmrsab-export.json").is_file():
            export(short, folder, precision)

    def integrals(T_end: float, folder: Path | None, x0: float = -2.0) -> dict[str, float]:
        sc = wmrsab.paper_scenario(  # a sample every tenth of T: few rows, and T and 0.9 T both whole multiples
            ic=(x0, 5.0, 7 * math.pi / 4),
            controller={"period": args.period},
            simulation={"T": T_end, "sample": 0.1 * T, "h_max": args.period},
        )
        r = wmrsab.simulate(sc, controller=folder) if folder else wmrsab.simulate(sc)
        if r.status != "ok":
            raise SystemExit(f"export_hours: the run to {T_end:g} s {r.status}: {r.message}")
        return {k: r.indices[k] * T_end for k in INDEX_NAMES}  # the integral over [0, T_end]

    runs, seconds = {}, {}
    ulp_apart = -2.0 * (1 + 2.0**-52)  # the main start's x(0), one ulp off
    cases = (("simulation", None, -2.0), ("one ulp apart", None, ulp_apart), ("double", folders["double"], -2.0),
             ("single", folders["single"], -2.0))  # fmt: skip
    for name, folder, x0 in cases:
        t0 = time.perf_counter()
        whole, head = integrals(T, folder, x0), integrals(0.9 * T, folder, x0)
        runs[name] = {k: (whole[k] - head[k]) / (0.1 * T) for k in INDEX_NAMES}
        seconds[name] = time.perf_counter() - t0
        print(f"{name}: {seconds[name]:.0f} s", flush=True)
    single = {k: abs(runs["single"][k] / runs["double"][k] - 1) for k in INDEX_NAMES}
    double = {k: abs(runs["double"][k] / runs["simulation"][k] - 1) for k in INDEX_NAMES}
    sensitivity = {k: abs(runs["one ulp apart"][k] / runs["simulation"][k] - 1) for k in INDEX_NAMES}
    allowed = {k: max(DOUBLE_WITHIN, SENSITIVITY_MARGIN * sensitivity[k]) for k in INDEX_NAMES}
    print(
        f"\nthe last tenth of {args.hours:g} h at T_c = {args.period:g} s: indices (77)-(80) over [{0.9 * T:g}, {T:g}] s"
    )
    print(f"{'index':6} {'simulation':>12} {'double':>12} {'single':>12} {'one ulp apart':>14} {'double/sim-1':>13} "
          f"{'single/double-1':>16}")  # fmt: skip
    for k in INDEX_NAMES:
        print(f"{k:6} {runs['simulation'][k]:12.6g} {runs['double'][k]:12.6g} {runs['single'][k]:12.6g} "
              f"{sensitivity[k]:14.2e} {double[k]:13.2e} {single[k]:16.2e}")  # fmt: skip
    ok = max(single.values()) <= SINGLE_WITHIN and all(double[k] <= allowed[k] for k in INDEX_NAMES)
    report = {"hours": args.hours, "period": args.period, "window": [0.9 * T, T], "indices": runs,
              "single_vs_double": single, "double_vs_simulation": double, "one_ulp_sensitivity": sensitivity,
              "double_allowed": allowed, "seconds": seconds, "ok": ok}  # fmt: skip
    (out / "hours.json").write_text(json.dumps(report, indent=1) + "\n")
    print(
        f"\n{'within' if ok else 'NOT within'} {SINGLE_WITHIN:.0%} (single) and {DOUBLE_WITHIN:g} (double); {out / 'hours.json'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
