"""`mhvcsp search SCRIPT.toml --out DIR`: the placement search of a script's key segments only.

Writes, atomically, ``DIR/solutions/NAME.csv`` (FORMATS.md) and ``DIR/result.json`` with, per
key segment, ``name``, ``solutions``, ``survivors``, ``seconds`` (and ``explanation`` for an empty
group), plus the script path and the versions.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable, Sequence

from .errors import ScriptError, suggest
from .io import atomic_output_dir, check_output_dir, versions, write_json

__all__ = ["run_search", "survivors_table"]


def survivors_table(results) -> "rich.table.Table":  # noqa: F821
    """A rich table: one row per key segment, one column per stage."""
    from rich.table import Table

    stages: list[str] = []
    for r in results:
        for name, _ in r.survivors:
            if name not in stages:
                stages.append(name)
    table = Table(title="placement search: poses left after each stage")
    table.add_column("key")
    for s in stages:
        table.add_column(s, justify="right")
    table.add_column("seconds", justify="right")
    for r in results:
        counts = dict(r.survivors)
        table.add_row(r.name, *[f"{counts[s]:,}" if s in counts else "" for s in stages],
                      f"{r.seconds:.2f}")
    return table


def run_search(
    script,
    keys: Sequence[str] | None,
    out: str | os.PathLike,
    *,
    workers: int | None = None,
    client=None,
    progress: Callable[[str, int, int], None] | None = None,
    console=None,
) -> list:
    """Search the key segments `keys` (names; ``None``: all) of `script` and write the results.

    Parameters
    ----------
    script : str, os.PathLike or mhvcsp.inputs.script.EditScript
        The edit script.
    keys : sequence of str or None
        Key segment names, in any order (they are searched in script order).
    out : path
        Output folder, replaced atomically.
    workers, client
        As for `mhvcsp.search.search`; `client` may be a scheduler address.
    progress : callable(stage, done, total), optional
    console : rich.console.Console, optional
        Where the survivors table is printed; ``None`` prints nothing.

    Returns
    -------
    list of SearchResult, in script order.
    """
    from .plan import iter_key_problems, plan_edit
    from .search import search_many

    out = check_output_dir(out)
    plan = plan_edit(script)
    names = [k.name for k in plan.script.keys]
    if keys:
        for name in keys:
            if name not in names:
                raise ScriptError(
                    f"{plan.script.source}: no key segment named {name!r}{suggest(name, names)}; "
                    f"the script has {', '.join(names)}")
        indices = [i for i, n in enumerate(names) if n in set(keys)]
    else:
        indices = list(range(len(names)))
    t0 = time.perf_counter()
    problems = []
    if progress is not None:
        progress("mhv", 0, len(indices))
    for n, problem in enumerate(iter_key_problems(plan, indices)):
        problems.append(problem)
        if progress is not None and n + 1 < len(indices):
            progress("mhv", n + 1, len(indices))
    if progress is not None:
        progress("search", 0, len(indices))
    results = search_many(problems, workers=workers, client=client,
                          progress=None if progress is None else
                          (lambda d, total: progress("search", d, total)))
    with atomic_output_dir(out) as tmp:
        (tmp / "solutions").mkdir()
        for r in results:
            r.group.to_csv(tmp / "solutions" / f"{r.name}.csv")
        write_json(tmp / "result.json", {
            "script": str(Path(plan.script.source).absolute()),
            "key": [r.to_json() for r in results],
            "timing": {"search": round(time.perf_counter() - t0, 6)},
            "versions": versions(),
        })
    if console is not None:
        console.print(survivors_table(results))
        for r in results:
            if r.explanation:
                console.print(f"[bold]{r.name}[/bold]: no solution: {r.explanation}")
    return results
