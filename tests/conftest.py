import contextlib
import io
import os
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session", autouse=True)
def private_compile_cache(tmp_path_factory):
    """Tests (and the processes they start) never write to the real ~/.cache/wmrsab, and build the
    compiled library once per run."""
    import os

    saved = os.environ.get("WMRSAB_CACHE")
    # one cache for the whole run: pytest-xdist's workers share their parent folder, and the compile's
    # lock builds the library once for all of them
    root = tmp_path_factory.getbasetemp()
    shared = root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root
    (shared / "wmrsab-cache").mkdir(exist_ok=True)
    os.environ["WMRSAB_CACHE"] = str(shared / "wmrsab-cache")
    yield
    if saved is None:
        os.environ.pop("WMRSAB_CACHE", None)
    else:
        os.environ["WMRSAB_CACHE"] = saved


def seeded_cache(folder: Path) -> Path:
    """A private compile cache at folder holding the run's built library (copied from the shared
    cache, built there first if need be): a test that damages a cached library then compiles only
    the rebuild it is about."""
    import shutil

    from wmrsab._runtime.compile import cache_root, compiled_library
    from wmrsab._runtime.generated import load_model

    lib = compiled_library(load_model().root)  # in the run's shared cache
    target = folder / "wmrsab" / lib.relative_to(cache_root())
    target.parent.mkdir(parents=True, exist_ok=True)
    for built in (lib, lib.with_suffix(".sha256")):
        shutil.copy2(built, target.parent / built.name)
    return folder


def computed_once(tmp_path_factory, name: str, compute):
    """compute() once per test run, however many pytest-xdist workers ask: the first computes it
    under a lock and pickles it into the run's shared folder, the others read it (a derivation of
    many seconds was repeated by every worker)."""
    import fcntl
    import pickle

    root = tmp_path_factory.getbasetemp()
    shared = root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root
    path = shared / f"{name}.pickle"
    with (shared / f"{name}.lock").open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            return pickle.loads(path.read_bytes())
        value = compute()
        path.write_bytes(pickle.dumps(value))
        return value


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


def run_cli(
    *args: str, cwd: Path | str | None = None, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess:
    """`wmrsab ARGS` as a user runs it: exit code, stdout and stderr. It runs in this process
    (cli.main, in the working folder cwd, with the default warning filters of a fresh interpreter),
    which saves an interpreter start per call; a changed environment gets its own process, as do
    the tests that need one (signals, pipes, another checkout), which start it themselves."""
    args = tuple(str(a) for a in args)
    if env:
        return subprocess.run(
            [sys.executable, "-m", "wmrsab.cli", *args], cwd=cwd or ROOT, capture_output=True, text=True,
            timeout=600, env={**os.environ, **env},
        )  # fmt: skip
    from wmrsab import cli

    out, err = io.StringIO(), io.StringIO()
    before = os.getcwd()
    try:
        os.chdir(cwd or ROOT)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), warnings.catch_warnings():
            warnings.simplefilter("default")  # as `python -m wmrsab.cli` starts (pytest's are "error")
            try:
                code = cli.main(list(args))
            except SystemExit as exc:  # argparse: --help, a usage error
                code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    finally:
        os.chdir(before)
    return subprocess.CompletedProcess(["wmrsab", *args], code, out.getvalue(), err.getvalue())


# A non-interactive shell's `&` starts pytest with SIGINT ignored, and every child would inherit that
# (Python then installs no KeyboardInterrupt handler, and the Ctrl-C tests' CLI runs never stop). A
# handled SIGINT is reset to the default on exec: the children take Ctrl-C as at a terminal.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_modifyitems(config, items):
    """A slow test says why it must be slow (@pytest.mark.slow(reason=...)): the tier it leaves is
    the one a contributor runs before every commit."""
    bare = [item.nodeid for item in items if (m := item.get_closest_marker("slow")) and not m.kwargs.get("reason")]
    if bare:
        raise pytest.UsageError(f"slow without a reason: {', '.join(bare)}")
    # the longest first: pytest-xdist hands the tests out in this order, and a long test handed out
    # last (the whole reproduce, minutes) keeps one core busy after the other has finished
    items.sort(key=lambda item: (item.get_closest_marker("first") is None, item.get_closest_marker("slow") is None))
