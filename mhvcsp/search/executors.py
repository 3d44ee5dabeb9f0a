"""Who evaluates the rotations: this process, local worker processes, or a Dask cluster.

Rotations are independent, so they are cut into chunks and evaluated anywhere; the results are
sorted by rotation index afterwards, so the outcome never depends on who ran what or when.
"""
from __future__ import annotations

from typing import Callable, Sequence

from ..parallel import forked_pool, inherited
from ..errors import ClusterError, MissingDependencyError
from .cascade import Prepared, RotationResult, evaluate_rotation

__all__ = ["run_rotations", "ClusterError", "ClusterWarning", "DASK_CONNECT_TIMEOUT",
           "DASK_RETRIES"]

DASK_CONNECT_TIMEOUT = "20s"
"""How long to try to reach a scheduler given by address before giving up."""

DASK_RETRIES = 2
"""Extra attempts of a chunk whose evaluation raised (a worker that dies is rescheduled by Dask
itself, up to its ``distributed.scheduler.allowed-failures``)."""


def _run_chunk(rotations: Sequence[int]) -> list[RotationResult]:
    """`evaluate_rotation` of `rotations` in a worker of `forked_pool`, whose payload is the
    prepared problem."""
    return [evaluate_rotation(inherited(), k) for k in rotations]


def _run_chunk_with(prep: Prepared, rotations: Sequence[int]) -> list[RotationResult]:
    return [evaluate_rotation(prep, k) for k in rotations]


def _chunks(rotations: Sequence[int], n: int) -> list[list[int]]:
    # interleaved, so that every chunk gets a fair mix of cheap and expensive rotations
    n = max(1, min(n, len(rotations)))
    return [list(rotations[c::n]) for c in range(n)]


def _largest_window(prep: Prepared, rotations: Sequence[int]) -> int:
    """The rotation whose translation window is largest (it reaches every stage if any does)."""
    def cells(k):
        r = prep.windows.get(k)
        return -1 if r is None else (r[1] - r[0] + 1) * (r[3] - r[2] + 1)
    return max(rotations, key=lambda k: (cells(k), -k))


def run_rotations(
    prep: Prepared,
    *,
    workers: int = 1,
    client=None,
    progress: Callable[[int, int], None] | None = None,
) -> list[RotationResult]:
    """Evaluate every rotation of `prep`; results sorted by rotation index.

    `client` (a ``distributed.Client`` or a scheduler address ``"tcp://host:port"``) sends the
    chunks to Dask workers; otherwise ``workers > 1`` uses a local process pool and
    ``workers == 1`` runs here. `progress(done, total)` is called as rotations finish.
    """
    rotations = list(prep.rotations)
    total = len(rotations)
    done = 0
    results: list[RotationResult] = []

    def report(batch):
        nonlocal done
        results.extend(batch)
        done += len(batch)
        if progress is not None:
            progress(done, total)

    if client is not None:
        _run_dask(prep, rotations, client, report)
    elif workers <= 1 or total <= 1:
        for k in rotations:
            report([evaluate_rotation(prep, k)])
    else:
        # one rotation here first: the compiled kernels it loads are then inherited by every
        # forked worker instead of being loaded again from numba's cache in each of them
        first = _largest_window(prep, rotations)
        report([evaluate_rotation(prep, first)])
        rotations = [k for k in rotations if k != first]
        chunks = _chunks(rotations, workers * 4)
        with forked_pool(min(workers, len(chunks)), prep) as pool:
            for batch in pool.map(_run_chunk, chunks):
                report(batch)
    results.sort(key=lambda r: r.k)
    return results


def _run_dask(prep: Prepared, rotations: list[int], client, report) -> None:
    try:
        distributed = __import__("distributed")
    except ImportError as exc:
        raise MissingDependencyError(
            "a Dask client or scheduler was given but dask.distributed is not installed; "
            "install it with: pip install 'mhvcsp[distributed]'") from exc
    own = None
    if isinstance(client, str):
        address = client
        try:
            own = client = distributed.Client(address, timeout=DASK_CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(
                f"could not reach the Dask scheduler at {address} within "
                f"{DASK_CONNECT_TIMEOUT}; check the address (tcp://host:port) and that the "
                "scheduler runs, or drop --scheduler to run on local processes") from exc
    try:
        address = getattr(client.scheduler, "address", None) or "the scheduler"
        try:
            n = max(1, sum(client.nthreads().values()))
            [scattered] = client.scatter([prep], broadcast=True)
            futures = [client.submit(_run_chunk_with, scattered, chunk, pure=False,
                                     retries=DASK_RETRIES)
                       for chunk in _chunks(rotations, n * 4)]
            for fut in distributed.as_completed(futures):
                report(fut.result())
            rerun = _rerun_chunks(client, futures)
        except distributed.KilledWorker as exc:
            raise ClusterError(
                "Dask workers died repeatedly while evaluating rotations "
                f"({_one_line(exc)}); {_WORKERS_ADVICE}") from exc
        except _lost_scheduler_errors(distributed) as exc:
            if (isinstance(exc, (OSError, TimeoutError))
                    and not isinstance(exc, distributed.comm.CommClosedError)
                    and client.status == "running"):
                raise   # raised by the task itself, not by a lost connection
            if getattr(exc, "reason", "scheduler-connection-lost") != "scheduler-connection-lost":
                raise ClusterError(
                    f"Dask workers died while holding the search's data ({exc.reason}); "
                    f"{_WORKERS_ADVICE}") from exc
            raise ClusterError(
                f"the Dask scheduler {address} went away or stopped answering during the search "
                f"({type(exc).__name__}); the search was not finished and nothing was written; "
                "restart the scheduler and run again, or drop --scheduler") from exc
        if rerun:
            import warnings

            warnings.warn(ClusterWarning(
                f"{rerun} of {len(futures)} chunks of rotations were run again on other Dask "
                "workers after the worker running them died; the result is the same"),
                stacklevel=3)
    finally:
        if own is not None:
            own.close()


_WORKERS_ADVICE = ("the search was not finished and nothing was written; give the workers more "
                   "memory, or run without --scheduler")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


class ClusterWarning(RuntimeWarning):
    """Work was retried on the Dask cluster (a worker died); the result is not affected."""


def _lost_scheduler_errors(distributed) -> tuple:
    import asyncio
    from concurrent.futures import CancelledError

    return (CancelledError, asyncio.CancelledError, distributed.comm.CommClosedError, OSError,
            TimeoutError)


def _rerun_chunks(client, futures) -> int:
    """How many of `futures` the scheduler had to start again because their worker died."""
    keys = [f.key for f in futures]

    def suspicious(dask_scheduler, keys=keys):
        tasks = dask_scheduler.tasks
        return sum(1 for k in keys if k in tasks and tasks[k].suspicious > 0)

    try:
        return int(client.run_on_scheduler(suspicious))
    except Exception:  # noqa: BLE001  (a report only; an older scheduler may lack the field)
        return 0
