"""Numba kernels compiled ahead, once, on every core: what a first run with an empty cache costs.

A kernel (``numba.njit(cache=True)``) compiles on its first call, in the process that calls
it, and writes numba's on-disk cache. With an empty cache the edit would compile its kernels
one after the other where each stage first needs them, and every forked worker again for
itself (the two search workers compiled the same search kernels side by side). Instead the
kernels carry the signatures the pipeline calls them with (`ahead`), and `compile_ahead`
compiles the ones numba's cache lacks at the start of the edit, dealt out to this process and
forked ones (`shares`: by measured seconds, the kernels that call a common helper together,
as each process would compile the helper again; the cache written by each), then loads what
the others compiled in this process, where the workers forked later inherit them; each
compiles with Python's cyclic garbage collector off (`without_cyclic_gc`) and without the
work numba does for nothing here (`lean_compile`). It never
changes what a kernel computes; a call with other types still compiles where it happens, as
without it.
"""
from __future__ import annotations

import contextlib
import re
from typing import Any, Callable, Collection, Iterator, Mapping, Sequence

__all__ = ["ahead", "compile_ahead", "load_ahead", "ahead_signatures", "missing_from_cache", "shares",
           "kernel_name", "drop_stale_caches", "without_cyclic_gc", "lean_compile", "lean_load",
           "quiet_llvm_lock", "LEAN_NUMBA"]

FINGERPRINT = "mhvcsp-kernel-sources.sha256"   # beside the first kernel's numba cache
LEAN_NUMBA = ("0.68",)   # numba releases whose private functions `lean_compile` replaces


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
    out = []
    for m in modules:
        for fn in vars(m).values():
            if (not hasattr(fn, "overloads")   # not a dispatcher (NUMBA_DISABLE_JIT)
                    or fn.py_func.__module__ != m.__name__   # imported from another module
                    or getattr(fn, "ahead_stage", None) in skip):
                continue
            if getattr(fn, "ahead_signatures", ()):
                out.extend((fn, args) for args in _argument_types(fn))
    return out


def _argument_types(fn) -> tuple:
    """The argument types of `fn`'s `ahead` signatures, parsed once per process (numba's
    parser evaluates each string: some 0.2 ms a signature, and an edit asks three times)."""
    parsed = getattr(fn, "_ahead_argument_types", None)
    if parsed is None or parsed[0] != fn.ahead_signatures:
        from numba.core import sigutils

        parsed = (fn.ahead_signatures,
                  tuple(tuple(sigutils.normalize_signature(sig)[0])
                        for sig in fn.ahead_signatures))
        fn._ahead_argument_types = parsed
    return parsed[1]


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


def _called(fn) -> list:
    """`fn` and the kernels it calls, through any depth of helpers (read from the names its
    code and theirs use), each once."""
    seen, todo, out = set(), [fn], []
    while todo:
        f = todo.pop()
        py = getattr(f, "py_func", None)
        if py is None or id(py) in seen:
            continue
        seen.add(id(py))
        out.append(f)
        todo.extend(py.__globals__.get(n) for n in py.__code__.co_names)
    return out


def _reached(fn) -> set:
    """The ids of the kernels `_called` by `fn` that compile on their own: not those numba
    inlines (``inline="always"``)."""
    return {id(f) for f in _called(fn)
            if getattr(f, "targetoptions", {}).get("inline", "never") != "always"}


def _bytecode(fn) -> int:
    """The bytecode size of `fn` and of every kernel it calls, inlined or not (bytes)."""
    return sum(len(f.py_func.__code__.co_code) for f in _called(fn))


SECONDS_PER_BYTE = 5e-4   # of `_bytecode`: the median of the kernels' measured compile seconds


def kernel_name(fn) -> str:
    """``module.function`` of a kernel, the key of `compile_ahead`'s `costs`."""
    return f"{fn.py_func.__module__}.{fn.__name__}"


def shares(items: Sequence[tuple[Any, tuple]], n: int, costs: Mapping[str, float] = {},
           ) -> list[list[tuple[Any, tuple]]]:
    """`items` (``(dispatcher, argument types)``) dealt out to at most `n` processes, costliest
    group first to the least loaded: the signatures whose kernels call a common kernel go
    together (each process would compile that callee again), and a signature costs its
    kernel's `costs` entry (seconds, by `kernel_name`), or its `_bytecode` times
    `SECONDS_PER_BYTE` when the table lacks it. Each share lists its items in their given
    order; the first share is the costliest."""
    parent = list(range(len(items)))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    owner: dict = {}
    for i, (fn, _) in enumerate(items):
        for k in _reached(fn):
            j = owner.setdefault(k, i)
            parent[root(i)] = root(j)
    groups: dict = {}
    for i in range(len(items)):
        groups.setdefault(root(i), []).append(i)
    cost = [costs.get(kernel_name(fn), _bytecode(fn) * SECONDS_PER_BYTE) for fn, _ in items]
    load = [0.0] * max(1, min(int(n), len(groups)))
    out: list[list[int]] = [[] for _ in load]
    for g in sorted(groups.values(), key=lambda g: (-sum(cost[i] for i in g), g[0])):
        k = min(range(len(load)), key=lambda k: (load[k], k))
        load[k] += sum(cost[i] for i in g)
        out[k].extend(g)
    out.sort(key=lambda rows: -sum(cost[i] for i in rows))
    return [[items[i] for i in sorted(rows)] for rows in out if rows]


_KERNEL_DECORATOR = re.compile(rb"^@(?:ahead|njit|numba\.njit)\b", re.MULTILINE)
"""A module-level kernel's decorator: what makes a module one whose kernels numba caches."""


def _numba_sources(package) -> list:
    """``(relative path, bytes)`` of every module of `package` that defines a kernel (a
    module-level ``@ahead``, ``@njit`` or ``@numba.njit``): modules that only mention numba
    (the edit's driver, the bench) change without emptying the cache."""
    from pathlib import Path

    root = Path(package.__file__).parent
    out = []
    for path in sorted(root.rglob("*.py")):
        data = path.read_bytes()
        if _KERNEL_DECORATOR.search(data):
            out.append((path.relative_to(root).as_posix(), data))
    return out


def drop_stale_caches(modules: Sequence, *, package=None) -> int:
    """Empty numba's on-disk cache of every kernel of `package` (default: this package) when
    any of its modules that use numba changed since the cache was written; the number of
    kernels whose cache was emptied (0 when nothing changed).

    Numba keys a kernel's cache on its own file only: a kernel that calls or inlines a helper
    of another module keeps its compiled copy of the old helper when only that module changes
    (a checkout, an editable install's update). A fingerprint of those modules' sources is
    kept beside the cache of the first kernel of `modules`; when it differs, every kernel of
    the package compiles again, once. Installed upgrades rewrite every file and never needed
    this; a working tree does."""
    import hashlib
    import importlib
    import os
    from pathlib import Path

    if package is None:
        package = importlib.import_module(__name__.rpartition(".")[0])
    declared = ahead_signatures(*modules)
    cache = getattr(declared[0][0], "_cache", None) if declared else None
    if not hasattr(cache, "_cache_path"):
        return 0   # no kernels, or NUMBA_DISABLE_JIT
    sources = _numba_sources(package)
    digest = hashlib.sha256()
    for name, data in sources:
        digest.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    mark = Path(cache._cache_path) / FINGERPRINT
    try:
        if mark.read_text().strip() == digest.hexdigest():
            return 0
    except OSError:
        pass
    dropped = 0
    for name, _ in sources:
        module = importlib.import_module(
            package.__name__ + "." + name.removesuffix(".py").replace("/", ".")
            .removesuffix(".__init__"))
        for fn in vars(module).values():
            if (getattr(fn, "py_func", None) is not None and hasattr(getattr(fn, "_cache", None),
                                                                      "flush")
                    and fn.py_func.__module__ == module.__name__):
                fn._cache.flush()
                dropped += 1
    try:
        os.makedirs(mark.parent, exist_ok=True)
        tmp = mark.with_name(f"{mark.name}.{os.getpid()}")
        tmp.write_text(digest.hexdigest() + "\n")
        os.replace(tmp, mark)
    except OSError:   # a read-only cache: numba falls back to compiling in memory
        pass
    return dropped


def _compile_all(items: Sequence[tuple[Any, tuple]], report=None) -> int:
    with without_cyclic_gc(), lean_compile():
        for fn, args in items:
            fn.compile(args)
    return len(items)


@contextlib.contextmanager
def lean_compile() -> Iterator[None]:
    """Numba compiles less in the ``with`` body, for the same machine code of every kernel.

    No C-callable wrapper (``cfunc``) is made for the kernels and helpers compiled: numba makes
    one beside the CPython wrapper of every function it compiles, numba's own array helpers
    too, for `numba.cfunc` and first-class function values, which the kernels never are (a
    kernel called from Python goes through its CPython wrapper, one called from a kernel
    directly). A helper inlined at the IR level (``inline="always"``) is translated from
    its bytecode and through numba's untyped passes once per process, not again at each of
    its call sites, and its IR is copied once per site, not twice (`_one_copy`). Numba's
    functions are put back as they were after it (the edit's other compiles, if any, are
    numba's own). All replace private numba functions, so they are made only on the numba
    releases they were checked against (`LEAN_NUMBA`); on any other the body compiles as
    numba does."""
    import numba
    from numba.core import inline_closurecall, lowering

    if ".".join(numba.__version__.split(".")[:2]) not in LEAN_NUMBA:
        yield
        return

    worker = inline_closurecall.InlineWorker
    saved = (lowering.BaseLower.create_cfunc_wrapper, worker.inline_function, worker.inline_ir)
    seen: dict = {}

    def inline_function(self, caller_ir, block, i, function, arg_typs=None):
        self.flags.enable_ssa = False   # as numba's `run_untyped_passes` sets the caller's
        # (the target context is a copy per compile, made from the flags: its class and the
        # flags key the IR)
        key = (function, self.flags.copy(), self.typingctx, type(self.targetctx),
               tuple(sorted((self.locals or {}).items(), key=repr)))
        if key not in seen:
            seen[key] = self.run_untyped_passes(function)
        return self.inline_ir(caller_ir, block, i, seen[key], function.__code__.co_freevars,
                              arg_typs=arg_typs)

    lowering.BaseLower.create_cfunc_wrapper = lambda self: None
    worker.inline_function = inline_function
    worker.inline_ir = _one_copy(saved[2])
    try:
        yield
    finally:
        (lowering.BaseLower.create_cfunc_wrapper, worker.inline_function,
         worker.inline_ir) = saved


def _one_copy(inline_ir: Callable) -> Callable:
    """numba 0.68's ``InlineWorker.inline_ir`` (`inline_ir`) copying the callee's IR once, not
    twice: numba copies it block by block before it changes it, then copies that copy for a
    result both of its callers drop; here the first copy is made before the call, and numba's
    two are that copy itself (`_SameBlocks` as its module's `copy`)."""
    import copy

    from numba.core import inline_closurecall

    def one_copy(self, caller_ir, block, i, callee_ir, callee_freevars, arg_typs=None):
        fresh = callee_ir.copy()
        fresh.blocks = {label: copy.deepcopy(b) for label, b in callee_ir.blocks.items()}
        module_copy = inline_closurecall.copy
        inline_closurecall.copy = _SameBlocks
        try:
            return inline_ir(self, caller_ir, block, i, fresh, callee_freevars,
                             arg_typs=arg_typs)
        finally:
            inline_closurecall.copy = module_copy
    return one_copy


class _SameBlocks:
    """The `copy` module as numba's ``inline_ir`` sees it under `_one_copy`: a block's deep
    copy is the block itself."""

    @staticmethod
    def deepcopy(x, memo=None):
        return x


@contextlib.contextmanager
def quiet_llvm_lock() -> Iterator[None]:
    """llvmlite's LLVM calls in the ``with`` body (this thread's) without the callbacks numba
    hangs on llvmlite's lock: numba fires a ``"numba:llvm_lock"`` event when any LLVM call
    takes the lock and another when it gives it back, for the ``llvm_lock`` timer of a
    compile's metadata, which nothing here reads. Loading a kernel from the cache makes some
    200 LLVM calls (its module's symbols walked three times), a compile many more; the events
    were a fifth of a warm edit's loads. The lock is held for the whole body (numba's own
    compiler lock already serialises what runs there), so no other thread's LLVM call sees
    the callbacks gone; they are put back before it is released."""
    from llvmlite.binding import ffi

    lock = getattr(ffi.lib, "_lock", None)
    if not isinstance(getattr(lock, "_cblist", None), list):   # another llvmlite: as it is
        yield
        return
    with lock:
        callbacks, lock._cblist = lock._cblist, []
        try:
            yield
        finally:
            lock._cblist = callbacks


@contextlib.contextmanager
def without_cyclic_gc() -> Iterator[None]:
    """Python's cyclic garbage collector off in the ``with`` body (as it was after it).

    Numba's compiler makes millions of objects that the collector scans again and again as it
    compiles: off, the paper edit's signatures compile in about 15 % less CPU, one after the
    other (59.6 -> 48.9 s, and 1.7 s for the collection after them; about 400 MB held until
    then, half that in each of two compiling processes; a forked compiler exits without
    collecting)."""
    import gc

    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def compile_ahead(modules: Sequence, *, workers: int | None = None,
                  skip: Collection[str] = (), costs: Mapping[str, float] = {},
                  load: Sequence | None = None) -> dict:
    """Compile the `ahead` signatures of the kernels of `modules` that numba's cache lacks,
    dealt out (`shares`, by their `costs`) to this process and `workers` - 1 forked ones,
    each writing the cache, then load here what the others compiled: the kernels of the
    modules `load` (default: all of `modules`; `load_ahead` loads the others' when asked).
    Where processes cannot be forked, or with one worker, they all compile here. Kernels of
    the stages in `skip` are neither compiled nor loaded (they compile when first called, if
    ever), and nor are the kernels' other specialisations in the cache or their helpers
    (loaded where called). Returns ``{"compiled": n, "here": n, "loaded": n}``: compiled in
    all, of them in this process, and signatures loaded from the cache into this process."""
    from .parallel import beside, can_fork, default_workers

    missing = missing_from_cache(*modules, skip=skip)
    workers = default_workers() if workers is None else int(workers)
    here = 0
    parts = shares(missing, workers if can_fork() else 1, costs)
    with contextlib.ExitStack() as stack:
        others = [stack.enter_context(beside(_compile_all, (part,), workers=workers))
                  for part in parts[1:]]   # forked before this process compiles anything
        if parts:
            here = _compile_all(parts[0])
        for done in others:
            done()
    loaded = load_ahead(*(modules if load is None else load), skip=skip)
    return {"compiled": len(missing), "here": here, "loaded": loaded}


def load_ahead(*modules, skip: Collection[str] = ()) -> int:
    """Load into this process the `ahead` signatures of the kernels of `modules` (but the
    stages in `skip`) that it lacks, from numba's cache (compiled here where the cache lacks
    them); how many. Safe beside threads that call other kernels (numba loads under its
    compiler lock), not beside a fork."""
    loaded = 0
    with lean_load():
        for fn, args in ahead_signatures(*modules, skip=skip):
            if args not in fn.overloads:
                fn.compile(args)   # from the cache; compiled where the cache is not writable
                loaded += 1
    return loaded


@contextlib.contextmanager
def lean_load() -> Iterator[None]:
    """Numba loads kernels from its on-disk cache in the ``with`` body (on any thread)
    without first filling its typing and lowering registries, which only compiling uses.

    Before every cache load numba refreshes its target context: the first time that imports
    and installs its whole library of implementations (about 0.3 s). A kernel loaded from
    the cache is machine code that needs only numba's runtime (`rtsys`, started here as the
    refresh would); what a loaded kernel's environment imports is still imported, and a
    compile, in the body or after it, still refreshes first (numba's ``compile_extra``
    does). Made only on the numba releases `LEAN_NUMBA` names; on any other the loads are
    numba's own."""
    import numba
    from numba.core import caching

    if ".".join(numba.__version__.split(".")[:2]) not in LEAN_NUMBA:
        yield
        return
    from numba.core.runtime import rtsys

    saved = caching.Cache.load_overload

    def load_overload(self, sig, target_context):
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors(), quiet_llvm_lock():
            return self._load_overload(sig, target_context)

    caching.Cache.load_overload = load_overload
    try:
        yield
    finally:
        caching.Cache.load_overload = saved
