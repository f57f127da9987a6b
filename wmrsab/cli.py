"""The `wmrsab` command: simulate, reproduce."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from wmrsab.errors import WmrsabError


def _table(title: str, rows: dict[str, dict[str, float]]) -> None:
    from rich.console import Console
    from rich.table import Table

    tab = Table(title=title)
    tab.add_column("run")
    for k in ("e1", "e2", "e3", "e4"):
        tab.add_column(k, justify="right")
    for name, idx in rows.items():
        tab.add_row(name, *("–" if k not in idx or not math.isfinite(idx[k]) else f"{idx[k]:.6g}" for k in ("e1", "e2", "e3", "e4")))
    Console().print(tab)


def _scenario(args):
    from wmrsab.scenario import Scenario, load, with_changes

    sc = load(args.scenario) if args.scenario else Scenario()
    if args.ic:
        sc = with_changes(sc, {"initial": {"q": tuple(args.ic)}}, origin="--ic")
    if getattr(args, "variant", None):
        sc = with_changes(sc, {"simulation": {"variant": args.variant}}, origin="--variant")
    return sc


def cmd_simulate(args) -> int:
    from wmrsab.output import write_run
    from wmrsab.simulate import simulate

    sc = _scenario(args)
    r = simulate(sc)
    out = Path(args.out)
    write_run(r, out)
    _table(f"indices (77)-(80), T = {sc.simulation.T:g} s, {sc.simulation.variant} plant", {"proposed": r.indices})
    print(f"{r.status}: {r.message}; wrote {out}")
    return 0 if r.status == "ok" else 4


def cmd_reproduce(args) -> int:
    from wmrsab.report import reproduce

    reproduce(Path(args.out), variant=args.variant or "derived")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="wmrsab", description="State augmented adaptive backstepping control of a WMR.")
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="run one scenario, write indices, series and figures")
    s.add_argument("--scenario", type=Path, help="scenario TOML (only the keys it changes)")
    s.add_argument("--ic", type=float, nargs=3, metavar=("X", "Y", "THETA"), help="initial posture")
    s.add_argument("--variant", choices=["derived", "printed"], help="plant matrices: derived (default) or as printed")
    s.add_argument("--out", default="wmrsab-run", help="output folder (default: wmrsab-run)")
    s.set_defaults(func=cmd_simulate)
    r = sub.add_parser("reproduce", help="every scenario of Section 4 into one report folder")
    r.add_argument("--out", default="report", help="report folder (default: report)")
    r.add_argument("--variant", choices=["derived", "printed"])
    r.set_defaults(func=cmd_reproduce)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except WmrsabError as exc:
        print(f"wmrsab: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("wmrsab: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
