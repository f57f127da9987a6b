"""Compile generated C once per source and flags into a per-user cache, published atomically."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from wmrsab.errors import CompilerUnavailable

FLAGS = ("-O3", "-fPIC", "-shared", "-fno-math-errno")
DRIVER = Path(__file__).resolve().parent / "_driver.c"


def cache_root() -> Path:
    base = os.environ.get("WMRSAB_CACHE") or os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "wmrsab"


def find_compiler() -> str:
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand) or cand
    raise CompilerUnavailable("no C compiler found (set CC, or install gcc)")


def library_key(sources: list[Path], compiler: str) -> str:
    h = hashlib.sha256()
    for src in sources:
        h.update(src.name.encode())
        h.update(src.read_bytes())
    h.update(" ".join((compiler, *FLAGS)).encode())
    return h.hexdigest()[:24]


def compiled_library(generated: Path) -> Path:
    """Path of the shared library for these generated sources, building it if needed.

    Several processes may start at once: each builds into its own temporary file and publishes it
    with os.replace, so a reader never sees a half-written library."""
    compiler = find_compiler()
    c_src, header = generated / "wmrsab_model.c", generated / "wmrsab_model.h"
    key = library_key([c_src, header, DRIVER], compiler)
    target = cache_root() / key / "libwmrsab.so"
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, suffix=".so.tmp")
    os.close(fd)
    cmd = [compiler, *FLAGS, f"-I{generated}", str(c_src), str(DRIVER), "-o", tmp, "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    except OSError as exc:
        os.unlink(tmp)
        raise CompilerUnavailable(f"C compiler {compiler} could not run: {exc}") from exc
    if proc.returncode != 0:
        os.unlink(tmp)
        first = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
        raise CompilerUnavailable(f"compiling generated code failed: {first}")
    os.replace(tmp, target)
    return target
