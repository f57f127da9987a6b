"""The verification gate: every check's outcome against the outcome recorded in derive/expected.py."""

from __future__ import annotations

from derive.checks import CONDITIONAL, HOLDS, Row
from derive.expected import EXPECTED

PASSING = (HOLDS, CONDITIONAL, "derived")  # the outcomes of a row not listed in EXPECTED


def unexpected(rows: list[Row]) -> list[str]:
    """One line per row whose outcome differs from the recorded one, and per recorded row not produced."""
    out = []
    seen = set()
    for r in rows:
        if r.id in seen:
            out.append(f"{r.id}: two checks share this name (make the 'checked' text unique)")
        seen.add(r.id)
        want = EXPECTED.get(r.id)
        if want is None and r.status not in PASSING:
            out.append(f"[{r.group}] {r.id}: {r.status} (expected to hold)")
        elif want is not None and r.status != want:
            out.append(f"[{r.group}] {r.id}: {r.status} (expected {want})")
    out += [
        f"{rid}: expected {want}, but no check of that name ran" for rid, want in EXPECTED.items() if rid not in seen
    ]
    return out
