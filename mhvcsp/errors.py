"""The one exception hierarchy of mhvcsp.

Every error the toolkit raises on purpose is a `MhvcspError`, and also an instance of the
matching builtin (`ValueError`, `FileNotFoundError`, ...), so callers can catch either. The
message is one sentence that names the file, key or frame at fault and says what to do. The
command line prints ``str(error)`` and exits with ``error.exit_code``; it never shows a
traceback unless ``--debug`` is given.
"""
from __future__ import annotations

import difflib
from typing import Iterable


class MhvcspError(Exception):
    """Base of every deliberate mhvcsp error."""

    exit_code = 2


class ScriptError(MhvcspError, ValueError):
    """The edit script is malformed: syntax, unknown key, wrong type or value."""


class InputNotFoundError(MhvcspError, FileNotFoundError):
    """A file or folder named by the script or the command line does not exist or is empty."""


class MeshError(MhvcspError, ValueError):
    """A frame file is not a usable mesh (unreadable, empty, NaN vertices, degenerate)."""


class HeadTrackError(MhvcspError, ValueError):
    """A head-track CSV is malformed (columns, missing frames, zero-length gaze)."""


class SegmentError(MhvcspError, ValueError):
    """Key segment ranges are out of range, reversed, overlapping or unpaired."""


class ResourceError(MhvcspError, MemoryError):
    """A request would need more memory or time than allowed; the message gives the estimate."""


class NoSolutionError(MhvcspError, RuntimeError):
    """A key segment's solution group is empty; the message says which constraint to relax."""

    exit_code = 3


class SolverError(MhvcspError, RuntimeError):
    """A numerical solver failed in a way that cannot be reported as a status."""


class OutputError(MhvcspError, OSError):
    """The output folder cannot be written (it is a file, or not writable)."""


class MissingDependencyError(MhvcspError, ImportError):
    """An optional dependency is not installed; the message names the extra to install."""


class WorkerError(MhvcspError, RuntimeError):
    """A local worker process died (killed from outside, or by the system out of memory)."""


class ClusterError(MhvcspError, ConnectionError):
    """The Dask cluster could not be reached, went away mid-run, or its workers kept dying."""


class Interrupted(KeyboardInterrupt):
    """A stop asked for by a signal (SIGINT, SIGTERM, SIGHUP), raised in the main thread and
    handled exactly as Ctrl-C is: work is abandoned, temporary output removed, nothing kept.
    ``signum`` is the signal; ``128 + signum`` the conventional exit status."""

    def __init__(self, signum: int):
        import signal

        self.signum = int(signum)
        name = signal.Signals(self.signum).name
        super().__init__("interrupted" if name == "SIGINT" else f"stopped by {name}")


def suggest(word: str, choices: Iterable[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the closest of `choices`, or ``""``."""
    match = difflib.get_close_matches(str(word), list(choices), n=1, cutoff=0.5)
    return f" (did you mean {match[0]!r}?)" if match else ""


def optional_import(module: str, extra: str):
    """Import `module`, or raise `MissingDependencyError` naming ``pip install 'mhvcsp[extra]'``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"{module} is needed for this feature but is not installed; "
            f"install it with: pip install 'mhvcsp[{extra}]'"
        ) from exc
