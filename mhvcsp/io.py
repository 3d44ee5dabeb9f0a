"""Safe output: every writer builds its results in a temporary folder and renames it into place.

An interrupted run (Ctrl-C, a crash, a killed process) therefore never leaves a half-written
result behind: the output folder is either as it was, or complete.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from .errors import OutputError

__all__ = ["atomic_output_dir", "check_output_dir", "write_json", "versions", "write_bytecode"]


def check_output_dir(out: str | os.PathLike) -> Path:
    """Validate an output folder path before any work starts; return it absolute."""
    out = Path(out).expanduser().absolute()
    if out.exists() and not out.is_dir():
        raise OutputError(f"output folder {out} is a file; give a folder path with --out")
    parent = out if out.exists() else out.parent
    while not parent.exists():
        parent = parent.parent
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"output folder {out} is not writable; choose another --out")
    return out


@contextlib.contextmanager
def atomic_output_dir(out: str | os.PathLike, *, keep: tuple[str, ...] = ()) -> Iterator[Path]:
    """Yield a fresh temporary folder beside `out`; on success it replaces `out`.

    Entries of an existing `out` named in `keep` (e.g. a cache folder, renders) are moved into
    the new folder before the swap unless the new folder already has them. On any exception
    (KeyboardInterrupt included) the temporary folder is removed and `out` is left untouched.
    """
    out = check_output_dir(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        yield tmp
        if out.exists():
            for name in keep:
                src, dst = out / name, tmp / name
                if src.exists() and not dst.exists():
                    shutil.move(str(src), str(dst))
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_json(path: str | os.PathLike, data, *, indent: int = 2) -> None:
    """Write JSON deterministically (sorted keys are not used: order is the writer's)."""
    text = json.dumps(data, indent=indent, allow_nan=False)   # dumps: C encoder when indent is None
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text + "\n")


def versions() -> dict[str, str]:
    """Versions of the toolkit and of its main dependencies."""
    from importlib import metadata

    from . import __version__

    out = {"mhvcsp": __version__}
    for dist in ("numpy", "scipy", "trimesh", "embreex", "casadi", "numba"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def write_bytecode(package=None) -> int:
    """Write the cached bytecode (``__pycache__/*.pyc``, as `py_compile` does) of every module
    of `package` (default: this package) that lacks it or whose source changed since; the
    number written. A module already current costs a stat and a 16-byte read.

    With ``PYTHONDONTWRITEBYTECODE`` set, Python compiles every module of the package from its
    source again in every process (0.3 s of CPU in an edit's parent on the paper workload's
    machine, on its serial path). `mhvcsp warm`, the install step that fills numba's cache of
    the same modules (which that variable never stopped either), writes it here; an edit never
    does, so the variable still holds for it. Nothing is written where the folder is not
    writable; it never changes what a module does."""
    import importlib
    import importlib.util
    import py_compile

    if package is None:
        package = importlib.import_module(__name__.rpartition(".")[0])
    magic = importlib.util.MAGIC_NUMBER
    written = 0
    for path in sorted(Path(package.__file__).parent.rglob("*.py")):
        cfile = importlib.util.cache_from_source(str(path))
        try:
            st = path.stat()
            with open(cfile, "rb") as fh:
                head = fh.read(16)
            if (head[:4] == magic and head[4:8] == bytes(4)
                    and int.from_bytes(head[8:12], "little") == int(st.st_mtime) & 0xFFFFFFFF
                    and int.from_bytes(head[12:16], "little") == st.st_size & 0xFFFFFFFF):
                continue   # current: what the import system checks for a timestamp pyc
        except OSError:
            pass
        folder = os.path.dirname(cfile)
        if not os.access(folder if os.path.isdir(folder) else path.parent, os.W_OK):
            continue   # read-only: compiling it here would be wasted
        try:
            py_compile.compile(str(path), cfile=cfile, doraise=True,
                               invalidation_mode=py_compile.PycInvalidationMode.TIMESTAMP)
            written += 1
        except (OSError, py_compile.PyCompileError):
            pass   # a read-only tree, or a module that does not compile (its import says why)
    return written
