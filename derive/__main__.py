"""python -m derive [--check] [--out DIR]: regenerate generated/ (or check that it is current).

Exit codes: 0 written (or current) and every check as expected; 1 a check's outcome differs from
derive/expected.py (rows named), or --check found stale files; 2 the model cannot be emitted
(e.g. a symbol no parameter declares), one line naming it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from pathlib import Path

from derive import emit, sections
from derive.parameters import UndeclaredSymbol
from derive.series import UndocumentedSeries

ROOT = Path(__file__).resolve().parent.parent


def _differing(fresh: Path, committed: Path) -> list[str]:
    names = {str(p.relative_to(fresh)) for p in fresh.rglob("*") if p.is_file()}
    if committed.exists():
        names |= {str(p.relative_to(committed)) for p in committed.rglob("*") if p.is_file()}
    stale = []
    for name in sorted(names):
        a, b = fresh / name, committed / name
        if (
            not (a.exists() and b.exists())
            or hashlib.sha256(a.read_bytes()).digest() != hashlib.sha256(b.read_bytes()).digest()
        ):
            stale.append(name)
    return stale


def _changed_inputs(manifest: Path) -> list[str]:
    """derive/ files whose hash differs from the one recorded when generated/ was written."""
    if not manifest.exists():
        return ["(no manifest)"]
    recorded = json.loads(manifest.read_text())["inputs"]
    current = emit.input_hashes()
    return sorted(k for k, v in current.items() if recorded.get(k) != v) + sorted(
        k for k in recorded if k not in current
    )


def _report_gate(failures: list[str]) -> None:
    print(
        f"derive: {len(failures)} check(s) differ from the outcomes recorded in derive/expected.py "
        "(see generated/VERIFICATION.md):",
        file=sys.stderr,
    )
    for line in failures:
        print(f"  {line}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m derive", description=__doc__)
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 naming stale files")
    ap.add_argument("--out", type=Path, default=ROOT / "generated")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    try:
        typed = args.out.resolve().parent / sections.RUNTIME_PATH
        if not args.check:
            files, failures = emit.write_all(args.out)
            if typed.parent.is_dir():  # a checkout's wmrsab/ beside the generated folder
                typed.write_text(sections.source())
            print(f"derive: wrote {len(files)} files to {args.out} in {time.perf_counter() - start:.1f} s")
            if failures:
                _report_gate(failures)
                return 1
            return 0
        changed = _changed_inputs(args.out / "manifest.json")
        if changed:  # an edited input means stale output: no need to regenerate to know it
            print(
                "derive --check: generated/ is stale (derive inputs changed since generation: "
                f"{', '.join('derive/' + c for c in changed)}); run `nox -s derive`",
                file=sys.stderr,
            )
            return 1
        with tempfile.TemporaryDirectory() as tmp:
            _, failures = emit.write_all(Path(tmp))
            stale = _differing(Path(tmp), args.out)
            if typed.parent.is_dir() and (not typed.is_file() or typed.read_text() != sections.source()):
                stale.append(str(sections.RUNTIME_PATH))
    except (emit.DeriveError, UndeclaredSymbol, UndocumentedSeries) as exc:
        print(f"derive: error: {exc}", file=sys.stderr)
        return 2
    if failures:
        _report_gate(failures)
    if stale:
        print(
            f"derive --check: generated/ is stale (files that differ: {', '.join(stale)}); run `nox -s derive`",
            file=sys.stderr,
        )
        return 1
    if failures:
        return 1
    print(f"derive --check: generated/ matches derive/ ({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
