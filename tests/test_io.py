"""Atomic output folders: complete or untouched."""
from __future__ import annotations

import pytest

from mhvcsp.errors import OutputError
from mhvcsp.io import atomic_output_dir, check_output_dir


def test_success_replaces_folder(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("old")
    (out / "cache").mkdir()
    (out / "cache" / "x").write_text("kept")
    with atomic_output_dir(out, keep=("cache",)) as tmp:
        (tmp / "new.txt").write_text("new")
        assert not (out / "new.txt").exists()
    assert (out / "new.txt").read_text() == "new"
    assert not (out / "old.txt").exists()
    assert (out / "cache" / "x").read_text() == "kept"
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_failure_leaves_folder_untouched(tmp_path, exc):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(exc):
        with atomic_output_dir(out) as tmp:
            (tmp / "half.txt").write_text("half")
            raise exc()
    assert sorted(p.name for p in out.iterdir()) == ["old.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_output_that_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        check_output_dir(f)


def test_write_bytecode_writes_what_the_import_system_reads(tmp_path, monkeypatch):
    import importlib
    import importlib.util
    import os
    import sys
    import types

    from mhvcsp.io import write_bytecode

    pkg = tmp_path / "bcpkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "mod.py").write_text("VALUE = 1\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "deep.py").write_text("VALUE = 2\n")
    (pkg / "broken.py").write_text("def (:\n")   # does not compile: skipped, nothing raised
    fake = types.SimpleNamespace(__file__=str(pkg / "__init__.py"))
    assert write_bytecode(fake) == 4
    assert write_bytecode(fake) == 0            # current: nothing written again
    mod = pkg / "mod.py"
    mod.write_text("VALUE = 10\n")
    st = mod.stat()
    os.utime(mod, (st.st_atime, st.st_mtime + 5))
    assert write_bytecode(fake) == 1            # a changed source: its bytecode again
    # the import system takes the written file as current: it loads it without compiling
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    compiled = []
    real = compile
    monkeypatch.setattr("builtins.compile", lambda *a, **k: compiled.append(a[1]) or real(*a, **k))
    importlib.invalidate_caches()
    assert importlib.import_module("bcpkg.mod").VALUE == 10
    assert importlib.import_module("bcpkg.sub.deep").VALUE == 2
    assert compiled == []
    assert os.path.exists(importlib.util.cache_from_source(str(mod)))
    for name in ("bcpkg.sub.deep", "bcpkg.sub", "bcpkg.mod", "bcpkg"):
        sys.modules.pop(name, None)


def test_write_bytecode_skips_a_read_only_tree(tmp_path, monkeypatch):
    """Where the folder cannot be written nothing is compiled (not even to be thrown away)."""
    import os
    import py_compile
    import types

    from mhvcsp.io import write_bytecode

    pkg = tmp_path / "ropkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "mod.py").write_text("VALUE = 1\n")
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p).startswith(str(pkg))
                        else real(p, mode))
    compiled = []
    monkeypatch.setattr(py_compile, "compile", lambda *a, **k: compiled.append(a))
    assert write_bytecode(types.SimpleNamespace(__file__=str(pkg / "__init__.py"))) == 0
    assert compiled == [] and not (pkg / "__pycache__").exists()
