"""Settings of the processes that mhvcsp owns (the command line and its worker processes)."""
from __future__ import annotations

__all__ = ["keep_freed_memory"]


def keep_freed_memory() -> None:
    """Let glibc keep freed memory mapped for reuse in this process (``mallopt``).

    The pipeline allocates and frees arrays of tens of MB per frame, key segment and rotation;
    by default glibc hands them back to the system and the next ones are faulted in page by page
    again. Kept, the paper bench's MHV building is about 25 % and its search about 15 % faster
    (measured in the same period). It changes the whole process, so only processes that are
    ours call it: the command line and the search's worker processes; a program using the
    Python API may call it too. Nothing is done where glibc is not the C library.
    """
    import ctypes

    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return
    M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
    mallopt(M_MMAP_THRESHOLD, ctypes.c_int(2**30))
    mallopt(M_TRIM_THRESHOLD, ctypes.c_int(2**31 - 1))
    mallopt(M_TOP_PAD, ctypes.c_int(2**28))
