"""Compile generated C once per source and flags into a per-user cache, published atomically."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

from wmrsab._runtime.inputs import PP_ORDER
from wmrsab.errors import CompilerUnavailable

# the spline's piece size is the runtime's (inputs.py), handed to driver.c rather than typed into it
FLAGS = ("-O3", "-fPIC", "-shared", "-fno-math-errno", "-fno-semantic-interposition", f"-DWMRSAB_PP_ORDER={PP_ORDER}")
DRIVER = Path(__file__).resolve().parent / "driver.c"
FAST_TANH = DRIVER.with_name("fast_tanh.h")  # included before every source (see the header)
SENSORS = DRIVER.with_name("sensors.h")  # the sensor model, which an export copies


def cache_root() -> Path:
    base = os.environ.get("WMRSAB_CACHE") or os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = str(Path.home() / ".cache")
        except RuntimeError:  # no HOME
            base = tempfile.gettempdir()
    return Path(base) / "wmrsab"


def find_compiler() -> str:
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand) or cand
    raise CompilerUnavailable("no C compiler found (set CC, or install gcc)")


def library_key(sources: list[Path], compiler: str, flags: tuple[str, ...] = FLAGS) -> str:
    h = hashlib.sha256()
    for src in sources:
        h.update(src.name.encode())
        h.update(src.read_bytes())
    h.update(" ".join((compiler, *flags)).encode())
    return h.hexdigest()[:24]


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _verified(target: Path) -> bool:
    """The library is the one that was built: its hash matches the hash file written beside it."""
    stamp = target.with_suffix(".sha256")
    try:
        return target.is_file() and stamp.read_text().strip() == _digest(target)
    except OSError:
        return False


def _clean_stale_builds(folder: Path, older_than: float = 600.0) -> None:
    """Remove *.so.tmp files left by builds that were killed (older than ten minutes)."""
    now = time.time()
    for tmp in folder.glob("*.so.tmp"):
        try:
            if now - tmp.stat().st_mtime > older_than:
                tmp.unlink()
        except OSError:
            pass


def _writable_cache() -> Path:
    """The cache folder, or a temporary one (with one warning) when it cannot be written."""
    root = cache_root()
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = root / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
        return root
    except OSError as exc:
        fallback = Path(tempfile.gettempdir()) / f"wmrsab-cache-{os.getuid()}"
        fallback.mkdir(parents=True, exist_ok=True)
        warnings.warn(
            f"compile cache {root} is not writable ({exc.strerror or exc}); using {fallback}",
            RuntimeWarning,
            stacklevel=3,
        )
        return fallback / "wmrsab"


def compiled_library(generated: Path) -> Path:
    """Path of the shared library for these generated sources, building it if needed."""
    c_src, header = generated / "wmrsab_model.c", generated / "wmrsab_model.h"
    headers = [generated / "wmrsab_variants.h", generated / "wmrsab_layout.h"]
    return cached_library(
        [c_src, header, *headers, DRIVER, FAST_TANH, SENSORS],
        FLAGS,
        ("-include", str(FAST_TANH), f"-I{generated}", str(c_src), str(DRIVER), "-lm"),
        "libwmrsab.so",
    )


def cached_library(sources: list[Path], flags: tuple[str, ...], args: tuple[str, ...], name: str) -> Path:
    """The library `name` built by `compiler *flags *args` from sources, from the cache or built once
    (keyed by the sources' bytes, the compiler and flags: the arguments name the inputs).

    Several processes may start at once: each builds into its own temporary file and publishes it
    with os.replace, so a reader never sees a half-written library. A library whose bytes do not
    match the hash written beside it (truncated, damaged) is rebuilt, never loaded."""
    compiler = find_compiler()
    key = library_key(sources, compiler, flags)
    target = cache_root() / key / name
    if _verified(target):
        return target
    target = _writable_cache() / key / name
    if _verified(target):
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with _build_lock(target.parent):  # processes that start at once (a sweep's, a test run's workers) build once
        if _verified(target):
            return target
        _build(compiler, [*flags, *args], target)
    return target


@contextlib.contextmanager
def _build_lock(folder: Path) -> Iterator[None]:
    """An exclusive lock on the cache folder of one key while its library is built; where locks
    cannot be taken (a file system without them) each process builds its own, as before."""
    try:
        fh = (folder / ".build.lock").open("a")
    except OSError:
        yield
        return
    try:
        with contextlib.suppress(OSError):
            fcntl.flock(fh, fcntl.LOCK_EX)
        yield
    finally:
        fh.close()


def _build(compiler: str, args: list[str], target: Path) -> None:
    _clean_stale_builds(target.parent)
    fd, tmp = tempfile.mkstemp(dir=target.parent, suffix=".so.tmp")
    os.close(fd)
    cmd = [compiler, *args, "-o", tmp]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    except OSError as exc:
        os.unlink(tmp)
        raise CompilerUnavailable(f"C compiler {compiler} could not run: {exc}") from exc
    if proc.returncode != 0:
        os.unlink(tmp)
        first = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
        raise CompilerUnavailable(f"compiling generated code failed: {first}")
    stamp = target.with_suffix(".sha256")
    stamp_tmp = stamp.with_name(f".{stamp.name}.{os.getpid()}.tmp")
    stamp_tmp.write_text(_digest(Path(tmp)) + "\n")
    os.replace(tmp, target)
    os.replace(stamp_tmp, stamp)
