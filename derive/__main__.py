"""python -m derive [--check] [--out DIR]: regenerate generated/ (or check that it is current)."""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

from derive import emit

ROOT = Path(__file__).resolve().parent.parent


def stale_files(committed: Path) -> list[str]:
    """Regenerate into a temporary folder and list every file that differs from committed/."""
    with tempfile.TemporaryDirectory() as tmp:
        fresh = Path(tmp)
        emit.write_all(fresh)
        names = {str(p.relative_to(fresh)) for p in fresh.rglob("*") if p.is_file()}
        names |= (
            {str(p.relative_to(committed)) for p in committed.rglob("*") if p.is_file()}
            if committed.exists()
            else set()
        )
        stale = []
        for name in sorted(names):
            a, b = fresh / name, committed / name
            if (
                not (a.exists() and b.exists())
                or hashlib.sha256(a.read_bytes()).digest() != hashlib.sha256(b.read_bytes()).digest()
            ):
                stale.append(name)
        return stale


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m derive", description=__doc__)
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 naming stale files")
    ap.add_argument("--out", type=Path, default=ROOT / "generated")
    args = ap.parse_args(argv)
    if not args.check:
        files = emit.write_all(args.out)
        print(f"derive: wrote {len(files)} files to {args.out}")
        return 0
    manifest = args.out / "manifest.json"
    changed = []
    if manifest.exists():
        recorded = json.loads(manifest.read_text())["inputs"]
        changed = sorted(k for k, v in emit.input_hashes().items() if recorded.get(k) != v)
        changed += sorted(k for k in recorded if k not in emit.input_hashes())
    stale = stale_files(args.out)
    if changed or stale:
        why = (
            f"derive inputs changed since generation: {', '.join('derive/' + c for c in changed)}; " if changed else ""
        )
        print(
            f"derive --check: generated/ is stale ({why}files that differ: {', '.join(stale) or 'none'}); run `nox -s derive`",
            file=sys.stderr,
        )
        return 1
    print("derive --check: generated/ matches derive/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
