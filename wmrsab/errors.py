"""Errors that the CLI reports as one line and a non-zero exit code."""


class WmrsabError(Exception):
    """Base class: a user-facing problem with a one-line message."""

    exit_code = 1


class ScenarioError(WmrsabError):
    """A scenario file or value is malformed, unknown or non-physical."""

    exit_code = 2


class StaleGeneratedCode(WmrsabError):
    """generated/ does not match derive/ or its manifest."""

    exit_code = 3


class CompilerUnavailable(WmrsabError):
    """No working C compiler (the runtime then falls back to the CasADi virtual machine)."""


class NamesItsSource(ScenarioError):
    """An input error whose message starts with the file or folder at fault (the CLI names no other)."""


class DamagedFile(NamesItsSource):
    """A file wmrsab wrote and reads back (a run folder, a journal, a sweep part, an export's
    metadata) is missing, unreadable or not of its shape."""


class ControllerFolderError(NamesItsSource):
    """A `--controller` export folder that cannot run this scenario (not an export, another
    version's, another scenario's)."""
