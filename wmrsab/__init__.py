"""wmrsab: state augmented adaptive backstepping control of a wheeled mobile robot.

The model and controllers are derived symbolically in derive/ (SymPy, never imported here),
emitted as C into generated/, compiled once, and run over the whole horizon in compiled code.
"""

from wmrsab.errors import ScenarioError, StaleGeneratedCode, WmrsabError
from wmrsab.result import Result
from wmrsab.scenario import PAPER_STARTS_76, Scenario, load, paper_scenario, with_changes
from wmrsab.simulate import simulate


def __getattr__(name: str) -> str:
    """__version__ on first use: importlib.metadata costs 25-55 ms at import, which every sweep's
    fork server paid before its first worker started (measured)."""
    if name != "__version__":
        raise AttributeError(f"module 'wmrsab' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("wmrsab")
    except PackageNotFoundError:  # a checkout on sys.path, not installed
        return "0+unknown"


__all__ = [
    "PAPER_STARTS_76",
    "Result",
    "Scenario",
    "ScenarioError",
    "StaleGeneratedCode",
    "WmrsabError",
    "__version__",
    "load",
    "paper_scenario",
    "simulate",
    "with_changes",
]
