"""Local parallelism: worker counts, thread maps, forked process pools.

Every process pool of mhvcsp is made here, so the one piece of module state that forking
needs lives in one place: `forked_pool` puts its payload (the data the workers need: key
problems, a prepared search, a choreography) into ``_INHERITED`` in each *child* as it starts,
and worker functions read it back with `inherited`. The parent's ``_INHERITED`` is never
set, so nothing leaks between calls. With fork the payload is inherited, not pickled.
"""
from __future__ import annotations

import contextlib
import os
from typing import Any, Callable, Iterator, Sequence

__all__ = ["default_workers", "keep_freed_memory", "ahead", "thread_map", "forked_pool",
           "inherited", "forked_map", "beside", "Claims", "can_fork", "stop_on_signals", "STOP_SIGNALS"]

STOP_SIGNALS = ("SIGTERM", "SIGHUP")
"""Signals that `stop_on_signals` turns into `mhvcsp.errors.Interrupted` besides Ctrl-C's SIGINT:
what ``timeout``, a job scheduler, ``docker stop`` or a closed terminal send."""

_INHERITED: Any = None


def default_workers() -> int:
    """All cores this process may use (its CPU affinity)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _workers(workers: int | None) -> int:
    return default_workers() if workers is None else int(workers)


def keep_freed_memory() -> None:
    """Let glibc keep freed memory mapped for reuse in this process (``mallopt``).

    The pipeline allocates and frees arrays of tens of MB per frame, key segment and rotation;
    by default glibc hands them back to the system and the next ones are faulted in page by page
    again. Kept, the paper bench's MHV building is about 25 % and its search about 15 % faster
    (measured in the same period). It changes the whole process, so only processes that are
    ours call it: the command line and the worker processes; a program using the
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


def can_fork() -> bool:
    """Whether this platform can start worker processes by fork."""
    import multiprocessing as mp

    return "fork" in mp.get_all_start_methods()


@contextlib.contextmanager
def ahead(fn: Callable, items: Sequence, workers: int | None = None, *,
          window: int | None = None) -> Iterator[Iterator]:
    """An iterator over ``fn(x) for x in items``, in order, computed ahead on `workers`
    threads (for kernels that release the GIL); the first failing item, in order, raises
    when reached, and work not started by then is dropped. With `window`, at most that many
    items are submitted and not yet taken (bounded memory when the consumer is slower)."""
    workers = _workers(workers)
    if workers <= 1 or len(items) < 2:
        yield (fn(x) for x in items)
        return
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=min(workers, len(items)))
    try:
        yield pool.map(fn, items) if window is None else _windowed(pool, fn, items, window)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _windowed(pool, fn: Callable, items: Sequence, window: int) -> Iterator:
    import collections

    rest = iter(items)
    pending = collections.deque(pool.submit(fn, x) for _, x in zip(range(max(1, window)), rest))
    while pending:
        future = pending.popleft()
        for x in rest:
            pending.append(pool.submit(fn, x))
            break
        yield future.result()


def thread_map(fn: Callable, items: Sequence, workers: int | None = None) -> list:
    """``[fn(x) for x in items]`` on `workers` threads (see `ahead`)."""
    with ahead(fn, items, workers) as results:
        return list(results)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[Callable[[], None]]:
    """While active (in the main thread), SIGINT (Ctrl-C), SIGTERM and SIGHUP raise
    `Interrupted` where the main thread is, so every ``with``/``finally`` on the way out runs:
    worker processes stopped, shared memory and temporary folders removed. Yields `handled`:
    call it where the stop is finally caught; from then on (and while the stop is still on its
    way out) signals are ignored, so that a second one cannot cut the cleanup short.
    Elsewhere: does nothing. A SIGINT ignored by the parent (``nohup``, ``&``) stays ignored.

    A raised stop can be lost: Python discards exceptions raised where it runs code on its own
    behalf (an at-fork hook, a ``__del__``, a weakref callback), and some libraries swallow
    everything (Cython's memoryview set-up in every module using memoryviews, run while
    numpy.random or scipy is imported, has a bare ``except: pass``). So until `handled` is
    called, a watcher thread checks every 50 ms that the stop is still being raised or handled
    in the main thread, and when it is not, delivers the signal again.
    """
    import signal
    import sys
    import threading

    from .errors import Interrupted

    if threading.current_thread() is not threading.main_thread():
        yield lambda: None
        return
    main = threading.main_thread().ident
    raised: list = []          # every Interrupted raised (one may have been dropped)
    done = threading.Event()   # handled, or the context left

    def ours(exc) -> bool:
        seen = set()
        while exc is not None and id(exc) not in seen:
            if any(exc is r for r in raised):
                return True
            seen.add(id(exc))
            exc = exc.__cause__ or exc.__context__
        return False

    def handler(signum, frame):
        if done.is_set() or (raised and ours(sys.exc_info()[1])):
            return
        exc = Interrupted(signum)
        raised.append(exc)
        if len(raised) == 1:
            threading.Thread(target=watch, daemon=True, name="mhvcsp-stop").start()
        raise exc

    def watch():
        while not done.wait(0.05):
            now = sys._current_exceptions().get(main)
            if isinstance(now, tuple):
                now = now[1]
            if not done.is_set() and not ours(now):
                signal.pthread_kill(main, raised[-1].signum)

    previous_hook = sys.unraisablehook

    def unraisable(info):   # a dropped stop: the watcher delivers it again
        if not isinstance(info.exc_value, Interrupted):
            return previous_hook(info)

    names = [n for n in STOP_SIGNALS if hasattr(signal, n)]
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        names.append("SIGINT")
    before = {n: signal.signal(getattr(signal, n), handler) for n in names}
    sys.unraisablehook = unraisable
    try:
        yield done.set
    finally:
        done.set()
        for n, old in before.items():
            signal.signal(getattr(signal, n), old)
        sys.unraisablehook = previous_hook


_PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> None:
    """Ask the kernel to SIGKILL this (worker) process when its parent dies (Linux), and exit
    now if that already happened between the fork and here."""
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - not Linux: the getppid check only
        pass
    if os.getppid() != parent:
        os._exit(1)


def _start_worker(payload: Any, keep_memory: bool, parent: int) -> None:
    global _INHERITED
    import signal

    _die_with_parent(parent)
    # the parent stops its workers itself: no inherited handler, no Ctrl-C traceback per worker
    for name in STOP_SIGNALS:
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if keep_memory:
        keep_freed_memory()
    _INHERITED = payload


def inherited() -> Any:
    """The payload of the `forked_pool` this worker process belongs to."""
    if _INHERITED is None:
        raise RuntimeError("inherited() is only meaningful in a worker of forked_pool")
    return _INHERITED


@contextlib.contextmanager
def forked_pool(workers: int, payload: Any, *, keep_memory: bool = True):
    """A `concurrent.futures.ProcessPoolExecutor` of `workers` processes started by fork
    (spawn where fork is unavailable, the payload then pickled) whose workers see `payload`
    through `inherited`; with `keep_memory` each worker calls `keep_freed_memory`.

    The workers die with this process (``PR_SET_PDEATHSIG``), ignore Ctrl-C and SIGTERM's
    handler of the parent, and are killed at once when the ``with`` body raises anything
    (Ctrl-C, `Interrupted`, an error): nothing waits for work that will not be used. A worker
    that dies (killed, out of memory) stops the pool with `mhvcsp.errors.WorkerError`.
    """
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    from .errors import WorkerError

    ctx = mp.get_context("fork" if can_fork() else "spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_start_worker,
                               initargs=(payload, keep_memory, os.getpid()))
    try:
        yield pool
    except BaseException as exc:
        _kill_workers(pool)
        if isinstance(exc, BrokenProcessPool):
            raise WorkerError(
                "a worker process died before finishing its work (killed from outside, or by "
                "the system when memory ran out); nothing was written; run again, with fewer "
                "--workers if memory is short") from exc
        raise
    pool.shutdown(wait=True)


def _kill_workers(pool) -> None:
    """SIGKILL the worker processes of a ProcessPoolExecutor, reap them, drop queued work."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        with contextlib.suppress(Exception):
            p.kill()
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(1.0)


def _run_forked_rows(rows: list) -> tuple[list, tuple | None]:
    """``([(value, warnings)] for the rows done, (row, exception) or None)``."""
    import warnings

    fn, items = inherited()
    out = []
    for r in rows:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                value = fn(items[r])
            except Exception as exc:  # noqa: BLE001  (raised in the parent, in item order)
                return out, (r, exc)
        out.append((value, [(w.category, str(w.message)) for w in caught]))
    return out, None


def forked_map(fn: Callable, items: Sequence, workers: int | None = None, *,
               one_by_one: bool = False) -> list:
    """``[fn(x) for x in items]`` on `workers` forked processes; `fn` and `items` are inherited,
    not pickled, and only the results come back, with the warnings each call gave (warned
    again here, in item order). Falls back to `thread_map` where processes cannot be forked.
    As there, the first failing item, in order, raises. The items are handed out in
    interleaved shares, or with `one_by_one` one at a time in order, each to the first free
    worker (items of very unequal cost, the costliest first)."""
    import warnings

    workers = _workers(workers)
    if workers <= 1 or len(items) < 2 or not can_fork():
        return thread_map(fn, items, workers)
    n = len(items) if one_by_one else min(len(items), 4 * workers)
    chunks = [list(range(c, len(items), n)) for c in range(n)]   # interleaved: fair shares
    done: dict = {}
    first_error: tuple | None = None
    with forked_pool(min(workers, n), (fn, items)) as pool:
        for rows, (results, error) in zip(chunks, pool.map(_run_forked_rows, chunks)):
            done.update(zip(rows, results))
            if error is not None and (first_error is None or error[0] < first_error[0]):
                first_error = error
    stop = len(items) if first_error is None else first_error[0]
    for r in range(stop):
        for category, message in done[r][1]:
            warnings.warn(message, category, stacklevel=2)
    if first_error is not None:
        raise first_error[1]
    return [done[r][0] for r in range(len(items))]


class Claims:
    """Names each taken once, by whichever process asks first: made before a fork (`beside`),
    it is shared by the parent and the child, so both can work through one list of items
    (the demo's group plots) without either doing one twice."""

    def __init__(self, names):
        import multiprocessing as mp

        self.names = tuple(names)
        self._taken = mp.get_context("fork" if can_fork() else "spawn").Array("b", len(self.names))

    def claim(self, name) -> bool:
        """Whether `name` was not taken yet (it is now)."""
        i = self.names.index(name)
        with self._taken.get_lock():
            if self._taken[i]:
                return False
            self._taken[i] = 1
            return True


def _beside_child(fn: Callable, args: tuple, conn, parent: int) -> None:
    _start_worker(None, True, parent)
    try:
        value = fn(*args, lambda *step: conn.send(("progress", step)))
        message = ("done", value)
    except BaseException as exc:  # noqa: BLE001  (raised in the parent)
        message = ("error", exc)
    try:
        conn.send(message)
    except Exception:  # noqa: BLE001  (an exception or value that does not pickle)
        from .errors import WorkerError

        conn.send(("error", WorkerError(f"the process beside failed: {message[1]!r}")))
    conn.close()


@contextlib.contextmanager
def beside(fn: Callable, args: tuple = (), progress: Callable | None = None, *,
           workers: int | None = None) -> Iterator[Callable[[], Any]]:
    """Run ``fn(*args, report)`` in one forked process while the ``with`` body runs here; the
    body calls the function it is given to wait for fn's value (fn's exception is raised
    there). The child inherits `args` (not pickled: frames held in memory are not loaded
    again); only the value comes back. ``report(stage, done, total)`` in the child calls
    `progress` here, on a thread (the stages of both processes on one `Reporter`). With one
    worker (`workers`, default all cores) or no fork, fn runs here when its value is asked for.

    The child dies with this process and is killed at once when the body raises (Ctrl-C,
    `Interrupted`, an error); a child that dies gives `mhvcsp.errors.WorkerError`.
    """
    quiet = progress or (lambda stage, done, total: None)
    if _workers(workers) <= 1 or not can_fork():
        yield lambda: fn(*args, quiet)
        return
    import multiprocessing as mp
    import threading

    from .errors import WorkerError

    ctx = mp.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_beside_child, args=(fn, args, send, os.getpid()), daemon=True)
    proc.start()
    send.close()   # the child holds the only writing end: its exit ends the reader
    outcome: list = []

    def read() -> None:
        try:
            while True:
                kind, value = receive.recv()
                if kind == "progress":
                    quiet(*value)
                else:
                    outcome.append((kind, value))
                    return
        except (EOFError, OSError):
            return

    reader = threading.Thread(target=read, name="mhvcsp-beside", daemon=True)
    reader.start()

    def result():
        reader.join()
        proc.join()
        if not outcome:
            raise WorkerError("the process beside died before finishing its work (killed from "
                              "outside, or by the system when memory ran out); run again")
        kind, value = outcome[0]
        if kind == "error":
            raise value
        return value

    try:
        yield result
    except BaseException:
        proc.kill()
        raise
    finally:
        proc.join()
        reader.join(5.0)
        receive.close()


def load_cached_kernels(*modules) -> int:
    """Load, in this process, every compiled overload that numba's on-disk cache holds for the
    jitted functions of `modules` and for their current code: worker processes forked after it
    inherit them instead of each loading them again (about 0.1 s each, per worker). Never
    compiles; returns how many overloads were loaded."""
    try:
        from numba.core.dispatcher import Dispatcher
    except ImportError:   # pragma: no cover - numba is a dependency
        return 0
    n = 0
    for m in modules:
        for fn in vars(m).values():
            cache = getattr(fn, "_cache", None)
            if not isinstance(fn, Dispatcher) or not hasattr(cache, "_cache_file"):
                continue
            try:
                codegen = fn.targetctx.codegen()
                for key in cache._cache_file._load_index():
                    sig = key[0]
                    if sig not in fn.overloads and key == cache._index_key(sig, codegen):
                        fn.compile(sig)
                        n += 1
            except Exception:   # a stale or unreadable cache: the workers load what they need
                continue
    return n
