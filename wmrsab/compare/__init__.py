"""The comparisons of Section 4: proposed vs ASMDAC (Table 5, Fig 11) and vs ASGRC (Table 7, Fig 12)."""

from wmrsab.compare.runs import (
    ASGRC_START,
    NOT_DEFINED,
    Asgrc,
    Asmdac,
    Comparison,
    _params,
    compare,
    refuse_unmodelled,
    run_comparison,
)

__all__ = [
    "ASGRC_START",
    "NOT_DEFINED",
    "Asgrc",
    "Asmdac",
    "Comparison",
    "_params",
    "compare",
    "refuse_unmodelled",
    "run_comparison",
]
