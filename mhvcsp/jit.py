"""Numba kernels compiled ahead, once, on every core: what a first run with an empty cache costs.

A kernel (``numba.njit(cache=True)``) compiles on its first call, in the process that calls
it, and writes numba's on-disk cache. With an empty cache the edit would compile its kernels
one after the other where each stage first needs them, and every forked worker again for
itself (the two search workers compiled the same search kernels side by side). Instead the
kernels carry the signatures the pipeline calls them with (`ahead`), and `compile_ahead`
compiles the ones numba's cache lacks at the start of the edit, shared out over this process
and forked ones (the cache written by each; a kernel's callees go with it, so that no two
processes compile the same callee), then loads the others' into this process, where the workers
forked later inherit them. It never changes what a kernel computes; a call with other
types still compiles where it happens, as without it.
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

__all__ = ["ahead", "compile_ahead", "ahead_signatures", "missing_from_cache"]


def ahead(*signatures: str) -> Callable:
    """Decorator (above ``@njit``): the numba signatures (strings, e.g. ``"(float64[:, ::1],
    int64)"``) this kernel is called with from Python; `compile_ahead` compiles them."""
    def mark(dispatcher):
        dispatcher.ahead_signatures = tuple(signatures)
        return dispatcher
    return mark


def ahead_signatures(*modules) -> list[tuple[Any, tuple]]:
    """``[(dispatcher, argument types)]`` of every `ahead` signature of the kernels of
    `modules`, in module and definition order."""
    from numba.core import sigutils

    out = []
    for m in modules:
        for fn in vars(m).values():
            if (not hasattr(fn, "overloads")   # not a dispatcher (NUMBA_DISABLE_JIT)
                    or fn.py_func.__module__ != m.__name__):   # imported from another module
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


def missing_from_cache(*modules) -> list[tuple[Any, tuple]]:
    """The `ahead_signatures` of `modules` neither compiled in this process nor in numba's
    on-disk cache for the kernels' current code."""
    index: dict = {}
    return [(fn, args) for fn, args in ahead_signatures(*modules)
            if args not in fn.overloads and not _cached(fn, args, index)]


def _is_dispatcher(f) -> bool:
    return hasattr(f, "py_func") and hasattr(f, "overloads")


def _parts(fn, args: tuple) -> dict:
    """``{key: rough compile cost}`` of `fn` with argument types `args` and of every kernel it
    calls that is compiled on its own (not ``inline="always"``, which is compiled into each
    caller): the bytecode of each, its inlined callees' included. A process compiles each of
    them once, whichever of its kernels calls it first. The key is the kernel's id, and
    ``(id, args)`` for `fn` itself when it has more than one signature."""
    parts: dict = {}
    todo = [fn]
    while todo:
        head = todo.pop()
        key = ((id(head), args) if head is fn and len(getattr(fn, "ahead_signatures", ())) > 1
               else id(head))
        if key in parts:
            continue
        size, seen, inner = 0, set(), [head]
        while inner:
            f = inner.pop()
            py = f.py_func
            if id(py) in seen:
                continue
            seen.add(id(py))
            size += len(py.__code__.co_code)
            for name in py.__code__.co_names:
                g = py.__globals__.get(name)
                if not _is_dispatcher(g):
                    continue
                if g.targetoptions.get("inline", "never") == "always":
                    inner.append(g)
                else:
                    todo.append(g)
        parts[key] = size
    return parts


def _shares(missing: list, n: int) -> list[list]:
    """`missing` ``[(kernel, argument types)]`` split into `n` lists, each for one process, by a
    greedy plan: the costliest first, each to the process where it adds least to the largest
    total (the callees a process already compiles cost it nothing again)."""
    parts = [_parts(fn, args) for fn, args in missing]
    order = sorted(range(len(missing)), key=lambda i: (-sum(parts[i].values()), i))
    shares: list[list] = [[] for _ in range(n)]
    known: list[set] = [set() for _ in range(n)]
    load = [0] * n
    for i in order:
        extra = [sum(c for k, c in parts[i].items() if k not in known[w]) for w in range(n)]
        w = min(range(n), key=lambda w: (max(load[w] + extra[w], max(load)), load[w] + extra[w], w))
        shares[w].append(missing[i])
        known[w].update(parts[i])
        load[w] += extra[w]
    return [s for s in shares if s]


def _compile_share(share: int) -> int:
    from .parallel import inherited

    for fn, args in inherited()[share]:
        fn.compile(args)
    return len(inherited()[share])


def compile_ahead(modules: Sequence, *, workers: int | None = None) -> dict:
    """Compile the `ahead` signatures of the kernels of `modules` that numba's cache lacks,
    shared out over `workers` processes (`_shares`): this one compiles the first share, forked
    processes the others (each writing the cache), and this process then loads what they
    compiled (`mhvcsp.parallel.load_cached_kernels`). Where processes cannot be forked, or
    with one worker, everything compiles here. Returns ``{"compiled": n, "loaded": n}`` (the
    signatures compiled anywhere, the overloads loaded from the cache here)."""
    from .parallel import can_fork, default_workers, forked_pool, load_cached_kernels

    missing = missing_from_cache(*modules)
    workers = default_workers() if workers is None else int(workers)
    shares = _shares(missing, max(1, workers) if can_fork() else 1) if missing else [[]]
    if len(shares) > 1:
        with forked_pool(len(shares) - 1, shares, keep_memory=False) as pool:
            others = [pool.submit(_compile_share, k) for k in range(1, len(shares))]
            for fn, args in shares[0]:
                fn.compile(args)
            for f in others:
                f.result()
    else:
        for fn, args in shares[0]:
            fn.compile(args)
    loaded = load_cached_kernels(*modules)
    for fn, args in missing_from_cache(*modules):   # the cache is not writable: compile here
        fn.compile(args)
    return {"compiled": len(missing), "loaded": loaded}
