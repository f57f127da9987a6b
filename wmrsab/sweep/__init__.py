"""Sweeps: a TOML spec expanded into runs (spec), executed on every core or a Dask cluster into a
resumable Parquet folder (run), and their figures (plots)."""

from wmrsab.sweep.run import INDICES, Store, SweepWorkerLost, execute, run_batch, run_row, timed_rate
from wmrsab.sweep.spec import Field, Sweep, from_dict, load_spec, parse_field

__all__ = [
    "INDICES",
    "Field",
    "Store",
    "Sweep",
    "SweepWorkerLost",
    "execute",
    "from_dict",
    "load_spec",
    "parse_field",
    "run_batch",
    "run_row",
    "timed_rate",
]
