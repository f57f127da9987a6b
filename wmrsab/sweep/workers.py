"""Where runs execute: a pool of local worker processes or an existing Dask cluster, behind one
interface that takes units of work as they come and hands back each finished unit's rows.

Sweeps submit every unit at once; a tune submits the next batch of candidates while the current
one runs, so the workers never wait for the optimiser.
"""

from __future__ import annotations

import os
import warnings
from collections import deque
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Self

from wmrsab.errors import ScenarioError, WmrsabError

_ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class SweepWorkerLost(WmrsabError):
    exit_code = 5


def _die_with_parent() -> None:
    """Worker initializer: a worker ends when its parent (the sweep, or its fork server) does, and
    leaves Ctrl-C to the parent (which keeps the finished units and ends the workers), so that no
    worker prints a KeyboardInterrupt traceback."""
    import signal

    from wmrsab._runtime.forkserver_guard import die_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()


def _context():
    """fork when this process runs no other thread: the workers start at once with the runtime
    loaded (200 runs on 2 cores: 244-366 runs/s, against 157-247 through a fork server; measured,
    issue 14). Otherwise a fork server with the runtime preloaded, so that nothing is forked from a
    process that runs threads (spawn would re-import numpy/CasADi/pandas in every worker)."""
    import multiprocessing as mp
    import threading

    if threading.active_count() == 1 and "fork" in mp.get_all_start_methods():
        return mp.get_context("fork")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(
        ["wmrsab._runtime.forkserver_guard", "wmrsab.simulate", "wmrsab.sweep.run", "wmrsab._runtime.preload"]
    )
    return ctx


NETWORK_PROTOCOLS = ("tcp", "tls", "ws", "wss", "ucx")  # Dask's comm backends that reach another machine


def scheduler_address(address: str) -> str:
    """address, checked as Dask parses it (protocol://host:port) before anything is computed or
    connects: one line and exit 2 for an empty one, an unknown protocol, no host or a port outside
    1..65535 (which Dask tried to reach for 10 s, or ran locally for an empty one)."""
    try:
        from distributed.comm import parse_address, parse_host_port
    except ImportError:
        raise WmrsabError('--scheduler needs dask.distributed: pip install "wmrsab[dask]"') from None

    def bad(why: object) -> ScenarioError:
        return ScenarioError(f"--scheduler {address!r}: not a Dask scheduler address ({why}); e.g. tcp://host:8786")

    if not address.strip():
        raise bad("empty")
    try:
        protocol, location = parse_address(address)
        host, port = parse_host_port(location)
    except (ValueError, TypeError) as exc:
        raise bad(exc) from None
    if protocol not in NETWORK_PROTOCOLS:
        raise bad(f"protocol {protocol!r}: one of {', '.join(NETWORK_PROTOCOLS)}")
    if not host:
        raise bad("no host")
    if not 1 <= int(port) <= 65535:
        raise bad(f"port {port}: 1..65535")
    return address


class Runner:
    """with Runner(fn, workers, scheduler) as r: r.submit(unit); rows = r.next_done().
    workers <= 1 without a scheduler: units run in this process, one per next_done()."""

    def __init__(self, fn: Callable[[Any], Any], workers: int, scheduler: str | None = None) -> None:
        self.fn, self.workers, self.scheduler = fn, workers, scheduler
        self.pending: set[Any] = set()
        self._inline: deque[Any] = deque()
        self._pool: Any = None
        self._client: Any = None
        self._completed: Any = None
        self._saved: dict[str, str | None] = {}

    def __enter__(self) -> Self:
        if self.scheduler is not None:
            self._connect()
        elif self.workers > 1:
            # one BLAS thread per worker of a fork server (as Dask's nanny does): spinning BLAS
            # threads of several workers otherwise fight over the cores. Forked workers keep the
            # parent's BLAS, which runs the loop's 16 x 16 products on one thread anyway (measured).
            self._saved = {k: os.environ.get(k) for k in _ONE_THREAD}
            os.environ.update(_ONE_THREAD)
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers, mp_context=_context(), initializer=_die_with_parent
            )
        return self

    def _connect(self) -> None:  # its address was parsed where the work came in (sweep.execute, tune.run)
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise WmrsabError('--scheduler needs dask.distributed: pip install "wmrsab[dask]"') from None
        try:
            self._client = Client(self.scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise WmrsabError(f"cannot reach the Dask scheduler at {self.scheduler}: {exc}") from None
        except (ValueError, TypeError, KeyError) as exc:  # what Dask's own parse still refuses
            raise ScenarioError(
                f"--scheduler {self.scheduler}: not a Dask scheduler address ({exc}); e.g. tcp://host:8786"
            ) from None
        self._completed = as_completed()

    def submit(self, unit: Any) -> None:
        if self._client is not None:
            fut = self._client.submit(self.fn, unit, pure=False)
            self._completed.add(fut)
            self.pending.add(fut)
        elif self._pool is not None:
            with warnings.catch_warnings():
                # Python >= 3.12 warns on fork when the process has other OS threads: here only
                # native pools such as OpenBLAS's, which handle fork themselves (pthread_atfork);
                # no Python thread runs (checked in _context). The workers are forked here.
                warnings.filterwarnings("ignore", r"This process .* is multi-threaded", DeprecationWarning)
                try:
                    self.pending.add(self._pool.submit(self.fn, unit))
                except BrokenProcessPool:
                    raise SweepWorkerLost("a sweep worker process died") from None
        else:
            self._inline.append(unit)

    def __len__(self) -> int:
        return len(self.pending) + len(self._inline)

    def next_done(self) -> Any:
        """The result of one finished unit (blocks until one finishes)."""
        if self._inline:
            return self.fn(self._inline.popleft())
        if self._client is not None:
            fut = next(self._completed)
            self.pending.discard(fut)
            return fut.result()
        done, _ = wait(self.pending, return_when=FIRST_COMPLETED)
        fut = done.pop()
        self.pending.discard(fut)
        try:
            return fut.result()
        except BrokenProcessPool:
            raise SweepWorkerLost("a sweep worker process died") from None

    def finished(self) -> list[Any]:
        """The results of the units that have finished but were not collected yet (no waiting):
        what an interrupted run keeps."""
        if self._pool is None:
            return []
        done = [f for f in self.pending if f.done() and not f.cancelled() and f.exception() is None]
        self.pending.difference_update(done)
        return [f.result() for f in done]

    def __exit__(self, kind, exc, tb) -> None:
        if self._pool is not None:
            if kind is not None:
                # on an error or Ctrl-C: the queued units are dropped and the running ones stopped
                # now (they would otherwise run to their end, 11-18 s on a sweep, issue 22)
                for proc in list(getattr(self._pool, "_processes", {}).values()):  # no public API for this
                    proc.terminate()
            self._pool.shutdown(wait=True, cancel_futures=kind is not None)
            for k, v in self._saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        if self._client is not None:
            self._client.close()
