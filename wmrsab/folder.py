"""Output folders that several commands share the rules of: one writer at a time, atomic files."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import IO

from wmrsab.errors import WmrsabError


def create(out: Path) -> None:
    """out as a folder (made with its parents), or one line saying why it cannot be."""
    if out.exists() and not out.is_dir():
        raise WmrsabError(f"--out {out}: is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise WmrsabError(f"--out {out}: cannot create the folder ({exc.strerror})") from None


class Held:
    """A folder's lock file, held: close() removes the file and releases the lock, so a finished
    command leaves no .lock behind. (A writer arriving in the instant between the two could lock the
    removed file while a third locks a new one; a second writer is refused, not queued, so that
    needs three at once.)"""

    def __init__(self, path: Path, fh: IO[str]) -> None:
        self.path, self._fh = path, fh

    def close(self) -> None:
        if self._fh.closed:
            return
        self.path.unlink(missing_ok=True)
        self._fh.close()


def lock(out: Path, what: str) -> Held:
    """An exclusive lock on out for this process (released by close()); a second writer is
    refused in one line (exit 1)."""
    path = out / ".lock"
    fh = path.open("a")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise WmrsabError(f"{out}: another {what} is writing this folder; wait for it or use another --out") from None
    return Held(path, fh)


def atomic_write(path: Path, text: str) -> None:
    """path holds either its old text or all of the new one, whenever the process dies."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
