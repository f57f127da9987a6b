"""Running a sweep: batches of compiled runs on every core or on a Dask cluster, one Parquet part
per finished batch, resumable (a rerun computes only the runs it lacks).

DIR/sweep.json   the spec's digest and fields (a different spec in the same DIR is refused)
DIR/parts/       part-<first run>.parquet, one per finished batch, written atomically
DIR/results.parquet   all rows sorted by run, rewritten at the end
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from wmrsab import folder
from wmrsab.errors import ScenarioError
from wmrsab.readback import Shape, read_json, read_parquet, refuse
from wmrsab.result import HEADING_SETTLED, INDEX_NAMES, WRAPPED_E2
from wmrsab.scenario import Scenario
from wmrsab.sweep.spec import Sweep
from wmrsab.sweep.workers import Runner, SweepWorkerLost, scheduler_address

SETTLE_POSITION = 0.05  # m: settled once |(e_p1, e_p2)| stays below this ...
SETTLE_HEADING = HEADING_SETTLED  # rad: ... and |e_p3| (wrapped) below this
INDICES = INDEX_NAMES


def run_row(run: int, sc: Scenario) -> dict[str, Any]:
    """One run -> its row: indices, status, peak |U|, final posture error, settling time."""
    from wmrsab.simulate import simulate

    return row_of(run, simulate(sc))


def mujoco_batch(batch: list[tuple[int, Scenario]]) -> list[dict[str, Any]]:
    """run_batch on the MuJoCo plant (the tune's verification): the same row of each run."""
    from wmrsab.mujoco.sim import run as mujoco_run

    return [{**row_of(run, mujoco_run(sc)), "plant": "mujoco"} for run, sc in batch]


def row_of(run: int, r: Any) -> dict[str, Any]:
    """The row of a finished run (a Result of the proposed loop)."""
    pos = np.hypot(r["e_p1"], r["e_p2"])
    # modulo 2 pi: (22) depends on sin(e_p3), so a robot that turned once more tracks just as well
    head = np.abs(np.angle(np.exp(1j * r["e_p3"])))
    act = r.actuators()  # only what the row needs (diagnostics() also checks Lyapunov rises)
    outside = np.flatnonzero((pos > SETTLE_POSITION) | (head > SETTLE_HEADING))
    # the applied voltages' energy, trapezoidal at the output samples (NaN past a divergence)
    energy = float(np.trapezoid(r["U1"] ** 2 + r["U2"] ** 2, r.t)) if r.status == "ok" else math.nan
    if r.status != "ok" or (len(outside) and outside[-1] == len(r.t) - 1):
        settling = math.nan
    else:
        settling = float(r.t[outside[-1] + 1]) if len(outside) else 0.0
    return {
        "run": run,
        **{k: r.indices[k] for k in INDICES},
        WRAPPED_E2: r.indices[WRAPPED_E2],
        "turns_off": r.turns_off,  # nonzero: settled whole turns off, e2 counts (2 pi k)^2 for it
        "status": r.status,  # ok | diverged; exceeding U_max is its own column
        "exceeds_U_max": act["exceeds_U_max"],
        "peak_abs_U": act["peak_abs_U"],
        "peak_abs_U_applied": act["peak_abs_U_applied"],
        "peak_abs_I": act["peak_abs_I"],
        "time_above_U_max": act["time_above_U_max"],
        # traction (derive/traction.py): NaN where the plant has no no-slip model (MuJoCo, comparisons)
        "peak_mu_required": act.get("peak_mu_required", math.nan),
        "time_above_mu": act.get("time_above_mu", math.nan),
        "control_energy": energy,
        "final_position_error": float(pos[-1]),
        "final_heading_error": float(head[-1]),
        "settling_time": settling,
        # the sampled controller's chattering (RMS of U above 5 Hz, second half); NaN in continuous time
        "chatter_rms": float(r.extra.get("chatter_rms", math.nan)),
    }


def run_batch(batch: list[tuple[int, Scenario]]) -> list[dict[str, Any]]:
    """The unit of work sent to a process or a Dask worker (module-level: picklable)."""
    return [run_row(run, sc) for run, sc in batch]


def stream_rows(
    batches: list, workers: int, scheduler: str | None = None, unit: Callable = run_batch
) -> Iterator[list[dict[str, Any]]]:
    """The rows of each batch as it finishes, on local processes or a Dask cluster (unit: run_batch,
    or mujoco_batch)."""
    with Runner(unit, workers, scheduler) as runner:
        for b in batches:
            runner.submit(b)
        try:
            while len(runner):
                yield runner.next_done()
        except KeyboardInterrupt:
            yield from runner.finished()  # what finished before Ctrl-C is saved, then the workers stop
            raise


PART_KEY = b"wmrsab_sweep_digest"  # Parquet metadata: the digest of the spec a part's rows belong to
SWEEP_META = Shape(
    {"type": "object", "properties": {
        "digest": {"type": "string"}, "runs": {"type": "integer", "minimum": 0}, "source": {"type": ["string", "null"]},
        "fields": {"type": "array", "items": {"type": "string"}},
        "files": {"type": "object", "additionalProperties": {"type": "string"}}},
     "required": ["digest", "files"]},
    "remove the folder or use another --out",
)  # fmt: skip


class Store:
    """DIR/parts/*.parquet; refuses a folder written by another spec."""

    def __init__(self, out: Path, sweep: Sweep) -> None:
        self.out, self.sweep = out, sweep
        self.parts = out / "parts"
        meta = out / "sweep.json"
        info = {
            "digest": sweep.digest,
            "runs": len(sweep),
            "fields": [f.name for f in sweep.fields],
            "source": sweep.source,
            "files": dict(sweep.files),
        }
        folder.create(out)
        if meta.exists():
            old = read_json(meta, SWEEP_META)
            if old["digest"] != sweep.digest:
                raise ScenarioError(
                    f"{out}: holds results of a different sweep spec ({old.get('source')}); use another --out"
                )
            for path, digest in sweep.files:
                if old["files"].get(path) != digest:
                    raise ScenarioError(
                        f"{out}: {path} changed since this sweep's rows were computed; its rows would mix two "
                        "trajectories (restore the file, or use another --out)"
                    )
        else:
            folder.atomic_write(meta, json.dumps(info, indent=1) + "\n")
        self.parts.mkdir(exist_ok=True)
        self.written: list[Any] = []  # the pyarrow tables of the parts this process wrote

    def lock(self):
        """An exclusive lock on the folder for this process: a second sweep into it is refused."""
        return folder.lock(self.out, "sweep")

    def _read(self, part: Path, columns: list[str] | None = None):
        """A part written for this spec (its digest in the Parquet metadata), with an integer run in
        range and, read whole, the status and index columns every row has; or one line saying not."""
        import pyarrow as pa

        remedy = "delete the part and rerun to recompute its runs (or use another --out)"
        required = ("run",) if columns else ("run", "status", *INDEX_NAMES)
        table = read_parquet(part, PART_KEY, self.sweep.digest, remedy, columns, required)
        if not pa.types.is_integer(table.schema.field("run").type):
            raise refuse(part, "no integer column run", remedy)
        runs = table.column("run").to_numpy(zero_copy_only=False)
        if runs.size and (runs.min() < 0 or runs.max() >= len(self.sweep)):
            raise refuse(part, f"run numbers outside 0..{len(self.sweep) - 1}", remedy)
        return table

    def done(self) -> set[int]:
        runs: set[int] = set()
        for part in sorted(self.parts.glob("part-*.parquet")):
            runs.update(self._read(part, ["run"]).column("run").to_pylist())
        return runs

    def write(self, rows: list[dict[str, Any]]) -> None:
        # pyarrow directly: through pandas a part took 12 ms of the parent's core, which the
        # workers share on a laptop (measured on 2 cores)
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist([{**_inputs(self.sweep, r["run"]), **r} for r in rows])
        table = table.replace_schema_metadata({PART_KEY: self.sweep.digest})  # whose rows these are
        first = min(r["run"] for r in rows)
        final = self.parts / f"part-{first:07d}.parquet"
        tmp = self.parts / f".tmp-{first:07d}-{os.getpid()}.parquet"
        pq.write_table(table, tmp)
        os.replace(tmp, final)
        self.written.append(table)

    def results(self, only_written: bool = False):
        """Every row, one per run, sorted by run, as a pyarrow table (None when there are none).
        only_written: the parts this process wrote are all there are (nothing was done before), so
        they are not read back (that took 40-65 ms of a 200-run sweep's end, measured)."""
        import numpy as np
        import pyarrow as pa

        parts = sorted(self.parts.glob("part-*.parquet"))
        tables = self.written if only_written else [self._read(p) for p in parts]
        if not tables:
            return None
        try:
            table = pa.concat_tables(tables, promote_options="default")
        except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:  # a part whose columns another part types otherwise
            raise refuse(self.parts, f"its parts disagree on their columns ({exc})", "use another --out") from None
        runs = table.column("run").to_numpy()
        # one row per run whatever happened (a part rewritten after an interruption repeats rows):
        # the last of each run, in run order
        _, last = np.unique(runs[::-1], return_index=True)
        return table.take(pa.array(len(runs) - 1 - last))


def _inputs(sweep: Sweep, run: int) -> dict[str, Any]:
    cols: dict[str, Any] = {}
    for name, v in sweep.values[run].items():
        if isinstance(v, (list, tuple)):
            cols.update({f"{name}[{i}]": float(x) for i, x in enumerate(v)})
            cols[f"{name}#"] = sweep.case(name, v)  # which of the listed vectors
        else:
            cols[name] = float(v)
    return cols


def _batches(todo: list[int], sweep: Sweep, workers: int) -> list[list[tuple[int, Scenario]]]:
    size = max(1, min(32, math.ceil(len(todo) / (4 * max(workers, 1)))))
    return [[(k, sweep.scenarios[k]) for k in todo[i : i + size]] for i in range(0, len(todo), size)]


def execute(
    sweep: Sweep,
    out: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Any:
    """Run the runs of sweep that out lacks (a rerun resumes), in batches on every core or a Dask
    cluster, and return every row.

    Args:
        sweep: a `Sweep` (`load_spec(FILE)` or `from_dict`).
        out: the folder: `results.parquet`, `parts/` (one Parquet file per finished batch), `sweep.json`.
        workers: local worker processes (default: every core).
        scheduler: a Dask scheduler address (`tcp://HOST:8786`) to run on instead.
        progress: called with (runs done, runs in all) as batches finish.

    Returns:
        A pandas DataFrame, one row per run: the swept fields, e1-e4, status, the peaks, settling
        time, control energy, traction (the column list: docs/sweeps.md).

    Raises:
        ScenarioError: the folder holds another spec's rows, or a CSV a run reads changed since.
        SweepWorkerLost: a local worker died (the finished batches are saved; rerun to finish).
        KeyboardInterrupt: Ctrl-C (the finished batches are saved).

    Example:
        >>> rows = execute(load_spec("examples/sweep-ics.toml"), Path("sweep-ics"))  # doctest: +SKIP
        >>> rows.groupby("gains.k3")["e1"].mean()  # doctest: +SKIP"""
    if scheduler is not None:
        scheduler_address(scheduler)
    store = Store(out, sweep)
    held = store.lock()
    try:
        return _execute(store, sweep, out, workers, scheduler, progress)
    finally:
        held.close()


def _execute(store: Store, sweep: Sweep, out: Path, workers, scheduler, progress) -> Any:
    done = store.done()
    todo = [k for k in range(len(sweep)) if k not in done]
    if todo and scheduler is None:
        from wmrsab._runtime.engine import VMEngine, engine

        if isinstance(engine(), VMEngine):  # no compiler: said once here, not once per worker
            os.environ["WMRSAB_VM_WARNED"] = "1"
    workers = workers or os.cpu_count() or 1
    tick = progress or (lambda n, total: None)
    tick(len(done), len(sweep))
    if todo:
        batches = _batches(todo, sweep, workers if scheduler is None else 8)
        stream: Iterable = stream_rows(batches, workers, scheduler)
        finished = len(done)
        try:
            for rows in stream:
                store.write(rows)
                finished += len(rows)
                tick(finished, len(sweep))
        except SweepWorkerLost as exc:
            n = len(store.done())
            raise SweepWorkerLost(
                f"{exc}; {n} of {len(sweep)} runs are saved in {out}; rerun the same command to compute the rest"
            ) from None
    import pandas as pd
    import pyarrow.parquet as pq

    table = store.results(only_written=not done)
    if table is None:
        return pd.DataFrame()
    tmp = out / f".results.{os.getpid()}.parquet"
    pq.write_table(table, tmp)
    os.replace(tmp, out / "results.parquet")
    return table.to_pandas()


def timed_rate(sweep: Sweep, out: Path, **kw: Any) -> float:
    """Runs per second of one execute() into a fresh folder (for the benchmark)."""
    t0 = time.perf_counter()
    execute(sweep, out, **kw)
    return len(sweep) / (time.perf_counter() - t0)
