"""`mhvcsp.jit`: kernels compiled ahead into an empty numba cache, on worker processes, and the
edit's kernels declaring the signatures the pipeline calls them with."""
from __future__ import annotations

import importlib
import json
import os
import pkgutil
import subprocess
import sys
import textwrap

import numba
import pytest

import mhvcsp

MODULE = textwrap.dedent("""
    import numba
    from mhvcsp.jit import ahead

    @ahead("(float64,)", "(int64[::1],)")
    @numba.njit(cache=True)
    def twice(x):
        return 2 * x

    @ahead("(float64,)")
    @numba.njit(cache=True)
    def thrice(x):
        return 3 * x
""")

PROBE = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[1])
    import numpy as np
    import kmod
    from mhvcsp.jit import compile_ahead, missing_from_cache
    before = len(missing_from_cache(kmod))
    done = compile_ahead([kmod], workers=int(sys.argv[2]))
    n = len(kmod.twice.overloads) + len(kmod.thrice.overloads)
    out = (kmod.twice(1.5), int(kmod.twice(np.arange(3))[2]), kmod.thrice(2.0))
    print(json.dumps([before, done, n, len(kmod.twice.overloads), out]))
""")


def _probe(folder, workers):
    out = subprocess.run([sys.executable, "-c", PROBE, str(folder), str(workers)], check=True,
                         capture_output=True, text=True,
                         env=dict(os.environ, NUMBA_CACHE_DIR=str(folder / "cache"),
                                  PYTHONPATH=os.pathsep.join(p for p in sys.path if p)))
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_compiles_what_the_cache_lacks_on_workers_then_loads_it(tmp_path):
    (tmp_path / "kmod.py").write_text(MODULE)
    # empty cache: three signatures compiled here and on a forked process, its share loaded
    before, done, n, n_twice, out = _probe(tmp_path, 2)
    assert before == 3 and done["compiled"] == 3 and n == 3
    assert done["here"] >= 1 and done["loaded"] >= 1 and done["here"] + done["loaded"] == 3
    assert out == [3.0, 4, 6.0]
    assert n_twice == 2          # the calls with the declared types compiled nothing more
    # a new process: nothing to compile, everything loaded from the cache
    before, done, n, _, out = _probe(tmp_path, 2)
    assert before == 0 and done == {"compiled": 0, "here": 0, "loaded": 3} and n == 3
    assert out == [3.0, 4, 6.0]


@numba.njit
def _helper(x):
    return x + 1


@numba.njit
def _calls_helper(x):
    return _helper(x)


@numba.njit
def _calls_helper_too(x):
    return 2 * _helper(x)


@numba.njit
def _alone(x):
    return 3 * x


@numba.njit(inline="always")
def _inlined(x):
    return x - 1


@numba.njit
def _inlines(x):
    return _inlined(x)


@numba.njit
def _inlines_too(x):
    return _inlined(x) + 1


def test_shares_keep_kernels_with_a_common_callee_together_and_balance_the_seconds():
    from numba import float64

    from mhvcsp.jit import kernel_name, shares

    kernels = [_calls_helper, _calls_helper_too, _alone, _inlines, _inlines_too]
    items = [(fn, (float64,)) for fn in kernels]
    costs = {kernel_name(fn): t for fn, t in zip(kernels, [1.0, 1.0, 3.0, 0.5, 0.5])}
    a, b, c, d, e = items
    # groups {a, b} (2 s: both compile _helper), {c} 3 s, {d}, {e} 0.5 s each (an inlined
    # helper is no common callee); the costliest group first to the least loaded process
    assert shares(items, 2, costs) == [[c], [a, b, d, e]]
    assert shares(items, 3, costs) == [[c], [a, b], [d, e]]
    assert shares(items, 1, costs) == [items]
    assert shares([], 2, costs) == []


def test_three_workers_compile_a_share_each(tmp_path):
    """Three shares: `twice`'s two signatures together (one kernel), `thrice`, `four`; the
    costliest here, the other two on a forked process each."""
    (tmp_path / "kmod.py").write_text(MODULE + textwrap.dedent("""
        @ahead("(float64,)")
        @numba.njit(cache=True)
        def four(x):
            return 4 * x
    """))
    before, done, n, _, out = _probe(tmp_path, 3)
    assert before == 4 and done == {"compiled": 4, "here": 2, "loaded": 2} and n == 3
    assert out == [3.0, 4, 6.0]


def test_one_worker_compiles_here(tmp_path):
    (tmp_path / "kmod.py").write_text(MODULE)
    before, done, n, _, _ = _probe(tmp_path, 1)
    assert before == 3 and done == {"compiled": 3, "here": 3, "loaded": 0} and n == 3


def _kernel_modules():
    """Every module of mhvcsp that has a kernel with `ahead` signatures."""
    found = []
    for info in pkgutil.walk_packages(mhvcsp.__path__, "mhvcsp."):
        if info.name in ("mhvcsp.__main__",):
            continue
        m = importlib.import_module(info.name)
        if any(getattr(v, "ahead_signatures", None) and v.py_func.__module__ == m.__name__
               for v in vars(m).values()):
            found.append(m)
    return found


def test_the_edit_compiles_every_module_with_signatures(monkeypatch):
    from mhvcsp import edit, jit

    seen = []
    monkeypatch.setattr(jit, "compile_ahead",
                        lambda modules, workers=None, skip=(), costs=None: seen.extend(modules))
    edit.compile_kernels(workers=1)
    assert {m.__name__ for m in _kernel_modules()} <= {m.__name__ for m in seen}


def test_the_kernels_of_a_stage_the_plan_does_not_run_are_left_out(monkeypatch):
    """Occlusion's and refinement's kernels are compiled ahead only for a plan that uses them
    (`mhvcsp warm`, without a plan, compiles them all)."""
    from types import SimpleNamespace

    from mhvcsp import edit, jit
    from mhvcsp.search import cones, finegrid

    skipped = []
    monkeypatch.setattr(jit, "compile_ahead",
                        lambda modules, workers=None, skip=(), costs=None:
                        skipped.append(set(skip)))
    vis = SimpleNamespace(occlusion=False)
    grid = SimpleNamespace(refine=False)
    script = SimpleNamespace(keys=[SimpleNamespace(visibility=None),
                                   SimpleNamespace(visibility=vis)], grid=grid, is_pair=True)
    plan = SimpleNamespace(script=script)
    edit.compile_kernels(plan=plan)
    vis.occlusion, grid.refine = True, True
    edit.compile_kernels(plan=plan)
    grid.refine = None                      # the default: on for a pair, off in a scene
    edit.compile_kernels(plan=plan)
    script.is_pair = False
    edit.compile_kernels(plan=plan)
    edit.compile_kernels()
    assert skipped == [{"occlusion", "refine", "sparse"}, {"sparse"}, {"sparse"},
                       {"refine", "sparse"}, set()]
    names = {fn.__name__ for fn, _ in jit.ahead_signatures(cones, finegrid)}
    left = {fn.__name__ for fn, _ in jit.ahead_signatures(cones, finegrid,
                                                         skip={"occlusion", "refine"})}
    assert names - left == {"_any_seen", "any_seen_from_table", "offsets_fidelity",
                            "offsets_placed_bricks"}


SIGNATURES = textwrap.dedent("""
    import importlib, json, pathlib, pkgutil, sys
    sys.path.insert(0, sys.argv[1])
    from numba.core import sigutils
    import mhvcsp
    from mhvcsp.cli import main
    from scenes import write_reach_scene
    root = pathlib.Path(sys.argv[2])
    script = write_reach_scene(root)
    assert main(["-q", "edit", str(script), "--out", str(root / "run"), "--workers", "1"]) == 0
    extra = {}
    for info in pkgutil.walk_packages(mhvcsp.__path__, "mhvcsp."):
        if info.name == "mhvcsp.__main__":
            continue
        m = importlib.import_module(info.name)
        for name, fn in vars(m).items():
            if getattr(fn, "py_func", None) is None or fn.py_func.__module__ != m.__name__:
                continue
            declared = {tuple(sigutils.normalize_signature(s)[0])
                        for s in getattr(fn, "ahead_signatures", ())}
            if declared:
                other = [str(s) for s in fn.signatures if tuple(s) not in declared]
                if other:
                    extra[f"{m.__name__}.{name}"] = other
    print(json.dumps(extra))
""")


@pytest.mark.slow
def test_the_edit_calls_its_kernels_with_the_declared_signatures_only(tmp_path):
    """After an edit of the reach scene (tests/scenes.py) in a new process with an empty numba
    cache (other tests call kernels with other types, and `compile_ahead` loads every cached
    overload), no kernel with `ahead` signatures has been compiled for other argument types:
    one specialisation each, the declared one. About a minute: it compiles every kernel."""
    here = os.path.dirname(os.path.abspath(__file__))
    out = subprocess.run([sys.executable, "-c", SIGNATURES, here, str(tmp_path)], check=True,
                         capture_output=True, text=True,
                         env=dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"),
                                  PYTHONPATH=os.pathsep.join(p for p in sys.path if p)))
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {}


STALE = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[1])
    from mhvcsp.jit import drop_stale_caches
    import pkg
    from pkg import k
    dropped = drop_stale_caches([k], package=pkg)
    print(json.dumps([dropped, k.kern(1.0)]))
""")


def test_a_kernel_compiles_again_when_only_its_helpers_module_changed(tmp_path):
    """Numba keys a kernel's cache on the kernel's own file: `k.kern` inlines `h.helper`, and
    after a change to h.py alone the cache would still hold the old helper. The fingerprint of
    the package's numba modules empties the cache then, once."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    helper = textwrap.dedent("""
        import numba

        @numba.njit(cache=True)
        def helper(x):
            return x + {}
    """)
    (pkg / "h.py").write_text(helper.format(1))
    (pkg / "k.py").write_text(textwrap.dedent("""
        import numba
        from mhvcsp.jit import ahead
        from .h import helper

        @ahead("(float64,)")
        @numba.njit(cache=True)
        def kern(x):
            return 10 * helper(x)
    """))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"),
               PYTHONPATH=os.pathsep.join(p for p in sys.path if p))

    def run():
        out = subprocess.run([sys.executable, "-c", STALE, str(tmp_path)], check=True,
                             capture_output=True, text=True, env=env)
        return json.loads(out.stdout.strip().splitlines()[-1])

    first = run()
    assert first[1] == 20.0
    assert run() == [0, 20.0]                 # nothing changed: the cache is kept
    (pkg / "h.py").write_text(helper.format(2))
    dropped, value = run()
    assert dropped >= 1 and value == 30.0     # the new helper, not the cached old one
    assert run() == [0, 30.0]
    driver = '"""Calls numba kernels ({}), defines none."""\nimport numba\n'
    (pkg / "d.py").write_text(driver.format(1))
    assert run() == [0, 30.0]                 # a module without kernels is not fingerprinted
    (pkg / "d.py").write_text(driver.format(2))
    assert run() == [0, 30.0]


def test_without_cyclic_gc_turns_the_collector_off_and_back_as_it_was():
    import gc

    from mhvcsp.jit import without_cyclic_gc

    assert gc.isenabled()
    with without_cyclic_gc():
        assert not gc.isenabled()
    assert gc.isenabled()
    gc.disable()
    try:
        with without_cyclic_gc():
            assert not gc.isenabled()
        assert not gc.isenabled()   # left off, as the caller had it
    finally:
        gc.enable()
    with pytest.raises(ValueError), without_cyclic_gc():
        raise ValueError
    assert gc.isenabled()


@numba.njit(inline="always")
def _lean_inlined(x):
    return 3.0 * x + 1.0


@numba.njit
def _lean_kernel(x):
    return _lean_inlined(x) - _lean_inlined(2.0 * x)   # the helper inlined at two sites


@numba.njit
def _lean_kernel_too(x):
    return _lean_inlined(x)


def test_lean_compile_makes_no_cfunc_wrapper_and_translates_an_inlined_helper_once(monkeypatch):
    from numba.core import inline_closurecall, lowering

    from mhvcsp.jit import LEAN_NUMBA, lean_compile

    if ".".join(numba.__version__.split(".")[:2]) not in LEAN_NUMBA:
        pytest.skip(f"lean_compile is plain numba on numba {numba.__version__}")

    before = (lowering.BaseLower.create_cfunc_wrapper,
              inline_closurecall.InlineWorker.inline_function)
    translated = []
    untyped = inline_closurecall.InlineWorker.run_untyped_passes
    monkeypatch.setattr(inline_closurecall.InlineWorker, "run_untyped_passes",
                        lambda self, func, enable_ssa=False:
                        translated.append(func) or untyped(self, func, enable_ssa))
    with lean_compile():
        _lean_kernel.compile((numba.float64,))
        _lean_kernel_too.compile((numba.float64,))
    assert translated == [_lean_inlined.py_func]   # three call sites, translated once
    assert (lowering.BaseLower.create_cfunc_wrapper,
            inline_closurecall.InlineWorker.inline_function) == before
    assert _lean_kernel(2.0) == (3.0 * 2.0 + 1.0) - (3.0 * 4.0 + 1.0)
    assert _lean_kernel_too(2.0) == 7.0
    _lean_kernel_too.compile((numba.int64,))        # outside: numba's own, wrapper and all
    assert len(translated) == 2

    def cfunc_address(fn, sig):
        cres = fn.overloads[sig]
        return cres.library.get_pointer_to_function(cres.fndesc.llvm_cfunc_wrapper_name)

    assert cfunc_address(_lean_kernel, (numba.float64,)) == 0
    assert cfunc_address(_lean_kernel_too, (numba.int64,)) != 0


@numba.njit
def _lean_two_sites(x):
    return _lean_inlined(x) * _lean_inlined(x + 1.0)


def test_lean_compile_copies_an_inlined_helpers_ir_once_per_call_site(monkeypatch):
    import copy

    from numba.core import inline_closurecall, ir

    from mhvcsp.jit import LEAN_NUMBA, lean_compile

    if ".".join(numba.__version__.split(".")[:2]) not in LEAN_NUMBA:
        pytest.skip(f"lean_compile is plain numba on numba {numba.__version__}")

    copied = []
    deepcopy = copy.deepcopy
    monkeypatch.setattr(copy, "deepcopy", lambda x, memo=None: (
        copied.append(x) if isinstance(x, ir.Block) else None) or deepcopy(x, memo))
    before = inline_closurecall.InlineWorker.inline_ir
    with lean_compile():
        _lean_two_sites.compile((numba.float64,))
    lean = len(copied)
    assert inline_closurecall.InlineWorker.inline_ir is before
    assert inline_closurecall.copy is copy
    _lean_two_sites.compile((numba.int64,))   # numba's own: two copies per site
    assert lean >= 2 and len(copied) - lean == 2 * lean
    assert _lean_two_sites(1.0) == 4.0 * 7.0
    assert _lean_two_sites(1) == 4.0 * 7.0


def test_lean_compile_leaves_numba_alone_on_an_unchecked_release(monkeypatch):
    from numba.core import inline_closurecall, lowering

    from mhvcsp.jit import lean_compile

    before = (lowering.BaseLower.create_cfunc_wrapper,
              inline_closurecall.InlineWorker.inline_function,
              inline_closurecall.InlineWorker.inline_ir)
    monkeypatch.setattr(numba, "__version__", "0.99.0")
    with lean_compile():
        assert (lowering.BaseLower.create_cfunc_wrapper,
                inline_closurecall.InlineWorker.inline_function,
                inline_closurecall.InlineWorker.inline_ir) == before


LEAN_LOAD = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[1])
    from numba.core import base
    refreshed = []
    was = base.BaseContext.refresh
    base.BaseContext.refresh = lambda self: (refreshed.append(1), was(self))[1]
    import numpy as np
    import kmod
    from mhvcsp.jit import compile_ahead, load_ahead
    if sys.argv[2] == "compile":
        compile_ahead([kmod], workers=1)
    else:
        n = load_ahead(kmod)
        loaded = (len(refreshed), n, kmod.twice(1.5), int(kmod.twice(np.arange(3))[2]),
                  kmod.thrice(2.0))
        kmod.thrice(np.arange(2.0))   # another type: compiled, so numba refreshes first
        print(json.dumps([*loaded, len(refreshed) > loaded[0]]))
""")


def test_load_ahead_loads_from_the_cache_without_refreshing_numbas_registries(tmp_path):
    """`load_ahead` (under `lean_load`) gives the cached kernels, the same values, without the
    target context's refresh; a compile after it still refreshes first."""
    (tmp_path / "kmod.py").write_text(MODULE)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"),
               PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    for mode in ("compile", "load"):
        out = subprocess.run([sys.executable, "-c", LEAN_LOAD, str(tmp_path), mode], check=True,
                             capture_output=True, text=True, env=env)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    from mhvcsp.jit import LEAN_NUMBA

    lean = ".".join(numba.__version__.split(".")[:2]) in LEAN_NUMBA
    assert got == [0 if lean else got[0], 3, 3.0, 4, 6.0, True]


def test_the_edit_loads_the_mhv_kernels_first_and_the_others_when_asked(monkeypatch):
    """With ``mhv_first`` the MHV stage's kernels are loaded by `compile_kernels` and the
    other modules' by its ``load_rest`` (on a thread beside the MHVs, `search_keys`)."""
    from mhvcsp import edit, jit

    calls = []
    monkeypatch.setattr(jit, "compile_ahead", lambda modules, workers=None, skip=(), costs=None,
                        load=None: calls.append(("compile", [m.__name__ for m in modules],
                                                 load)) or {"compiled": 0})
    monkeypatch.setattr(jit, "load_ahead", lambda *modules, skip=():
                        calls.append(("load", [m.__name__ for m in modules], set(skip))) or 7)
    done = edit.compile_kernels(workers=1, mhv_first=True)
    first = [m.__name__ for m in edit.mhv_kernel_modules()]
    every = [m.__name__ for m in edit.kernel_modules()]
    assert calls == [("compile", every, edit.mhv_kernel_modules())]
    assert done["load_rest"]() == 7
    assert calls[1] == ("load", [m for m in every if m not in first], set())
    assert set(first) < set(every)


def test_quiet_llvm_lock_fires_no_lock_events_inside_and_puts_the_callbacks_back():
    """Inside `quiet_llvm_lock` an LLVM call fires none of the callbacks hung on llvmlite's
    lock (numba's ``numba:llvm_lock`` events); after it they fire again, the list as it was."""
    from llvmlite import binding as ll
    from llvmlite.binding import ffi

    from mhvcsp.jit import quiet_llvm_lock

    fired = []
    ffi.register_lock_callback(lambda: fired.append("acq"), lambda: fired.append("rel"))
    try:
        before = list(ffi.lib._lock._cblist)
        with quiet_llvm_lock():
            fired.clear()
            ll.get_process_triple()
            assert fired == []
        fired.clear()
        ll.get_process_triple()   # two LLVM calls: the triple's string made, then freed
        assert len(fired) >= 2 and fired == ["acq", "rel"] * (len(fired) // 2)
        assert ffi.lib._lock._cblist == before
    finally:
        ffi.lib._lock._cblist.pop()


def test_ahead_signatures_are_parsed_once_per_kernel(monkeypatch):
    """`ahead_signatures` parses a kernel's signature strings the first time only (numba's
    parser evaluates each), and again when its declared strings change."""
    from numba.core import sigutils

    from mhvcsp import jit
    from mhvcsp.volumes import frames

    first = jit.ahead_signatures(frames)
    calls = []
    real = sigutils.normalize_signature
    monkeypatch.setattr(sigutils, "normalize_signature", lambda s: calls.append(s) or real(s))
    assert jit.ahead_signatures(frames) == first and calls == []
    fn = first[0][0]
    monkeypatch.setattr(fn, "ahead_signatures", fn.ahead_signatures + ("(float64[:, ::1],)",))
    again = jit.ahead_signatures(frames)
    assert len(calls) == len(fn.ahead_signatures)
    assert len(again) == len(first) + 1
