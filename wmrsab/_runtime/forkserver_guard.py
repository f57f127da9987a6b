"""Imported only by a sweep's fork server (its preload list): the fork server, and so the workers
forked from it, end when the sweep's process ends, even by kill -9 (Linux: PR_SET_PDEATHSIG)."""

import ctypes
import os
import signal


def die_with_parent() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return  # not Linux: the pool's own shutdown still ends idle workers
    if os.getppid() == 1:  # the parent died before the call above took effect
        os._exit(1)


die_with_parent()
