"""Imported only by a sweep's fork server (its preload list): the model's hash checks and the
compiled library are loaded once there, and every worker forked from it starts with them (about
13 ms per worker otherwise, measured). A failure here is left to the workers, which report it."""

import contextlib

from wmrsab._runtime.engine import engine
from wmrsab.errors import WmrsabError

with contextlib.suppress(WmrsabError):
    engine("auto")
