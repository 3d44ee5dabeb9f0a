"""Numba kernels compiled ahead, once, on every core: what a first run with an empty cache costs.

A kernel (``numba.njit(cache=True)``) compiles on its first call, in the process that calls
it, and writes numba's on-disk cache. With an empty cache the edit would compile its kernels
one after the other where each stage first needs them, and every forked worker again for
itself (the two search workers compiled the same search kernels side by side). Instead the
kernels carry the signatures the pipeline calls them with (`ahead`), and `compile_ahead`
compiles the ones numba's cache lacks at the start of the edit, shared out over forked
processes (the cache written by each), then loads every one of them in this process, where the
workers forked later inherit them. It never changes what a kernel computes; a call with other
types still compiles where it happens, as without it.
"""
from __future__ import annotations

from typing import Any, Callable, Collection, Sequence

__all__ = ["ahead", "compile_ahead", "ahead_signatures", "missing_from_cache"]


def ahead(*signatures: str, stage: str | None = None) -> Callable:
    """Decorator (above ``@njit``): the numba signatures (strings, e.g. ``"(float64[:, ::1],
    int64)"``) this kernel is called with from Python; `compile_ahead` compiles them. A kernel
    of an optional `stage` (``"occlusion"``, ``"refine"``) is left out where the caller says
    that stage does not run (`compile_ahead`'s `skip`)."""
    def mark(dispatcher):
        dispatcher.ahead_signatures = tuple(signatures)
        dispatcher.ahead_stage = stage
        return dispatcher
    return mark


def ahead_signatures(*modules, skip: Collection[str] = ()) -> list[tuple[Any, tuple]]:
    """``[(dispatcher, argument types)]`` of every `ahead` signature of the kernels of
    `modules`, in module and definition order, but those of the stages in `skip`."""
    from numba.core import sigutils

    out = []
    for m in modules:
        for fn in vars(m).values():
            if (not hasattr(fn, "overloads")   # not a dispatcher (NUMBA_DISABLE_JIT)
                    or fn.py_func.__module__ != m.__name__   # imported from another module
                    or getattr(fn, "ahead_stage", None) in skip):
                continue
            for sig in getattr(fn, "ahead_signatures", ()):
                args, _ = sigutils.normalize_signature(sig)
                out.append((fn, tuple(args)))
    return out


def _cached(fn, args: tuple, index: dict) -> bool:
    cache = getattr(fn, "_cache", None)
    if not hasattr(cache, "_cache_file"):
        return False
    if id(fn) not in index:
        try:
            index[id(fn)] = set(cache._cache_file._load_index())
        except Exception:   # noqa: BLE001  (an unreadable index: as if empty)
            index[id(fn)] = set()
    try:
        return cache._index_key(args, fn.targetctx.codegen()) in index[id(fn)]
    except Exception:   # noqa: BLE001  (a source file gone: numba compiles when called)
        return False


def missing_from_cache(*modules, skip: Collection[str] = ()) -> list[tuple[Any, tuple]]:
    """The `ahead_signatures` of `modules` (but the stages in `skip`) neither compiled in this
    process nor in numba's on-disk cache for the kernels' current code."""
    index: dict = {}
    return [(fn, args) for fn, args in ahead_signatures(*modules, skip=skip)
            if args not in fn.overloads and not _cached(fn, args, index)]


def _weight(fn) -> int:
    """A rough compile cost: the bytecode of the kernel and of the kernels it calls."""
    seen, todo, size = set(), [fn], 0
    while todo:
        f = todo.pop()
        py = getattr(f, "py_func", None)
        if py is None or id(py) in seen:
            continue
        seen.add(id(py))
        size += len(py.__code__.co_code)
        todo.extend(py.__globals__.get(n) for n in py.__code__.co_names)
    return size


def _compile_one(item: tuple) -> int:
    fn, args = item
    fn.compile(args)
    return 1


def compile_ahead(modules: Sequence, *, workers: int | None = None,
                  skip: Collection[str] = ()) -> dict:
    """Compile the `ahead` signatures of the kernels of `modules` that numba's cache lacks, on
    `workers` forked processes (the largest first; each writes the cache), then load every
    signature into this process (`mhvcsp.parallel.load_cached_kernels`). Where processes
    cannot be forked, or with one worker or one kernel to compile, they compile here. Kernels
    of the stages in `skip` are not compiled (they compile when first called, if ever).
    Returns ``{"compiled": n, "loaded": n}``."""
    from .parallel import can_fork, default_workers, forked_map, load_cached_kernels

    missing = missing_from_cache(*modules, skip=skip)
    missing.sort(key=lambda item: -_weight(item[0]))
    workers = default_workers() if workers is None else int(workers)
    if len(missing) > 1 and workers > 1 and can_fork():
        forked_map(_compile_one, missing, workers, one_by_one=True)
    else:
        for item in missing:
            _compile_one(item)
    loaded = load_cached_kernels(*modules)
    for fn, args in missing_from_cache(*modules, skip=skip):   # the cache is not writable
        fn.compile(args)
    return {"compiled": len(missing), "loaded": loaded}
