"""Several key segments at once: side by side on local processes, the same as one by one."""
from __future__ import annotations

import numpy as np
import pytest

from mhvcsp.constraints import Fidelity, Interaction, KeyProblem
from mhvcsp.constraints.dictionary import interaction_type
from mhvcsp.errors import ResourceError
from mhvcsp.search import search, search_many
from mhvcsp.search import memory
from test_search import P, sword_pair


def _problems():
    out = []
    for n, (kind, mode, deg) in enumerate([("lateral&lateral", "sometimes", 30.0),
                                           ("lateral&lateral", "always", 45.0),
                                           ("lateral&lateral", "sometimes", 90.0)]):
        A, B = sword_pair(shift=((n, 0, 0), (0, 0, 0)))
        out.append(KeyProblem(f"k{n}", A, B, (
            Interaction(interaction_type(kind, mode), parts=("sword", "sword")), Fidelity()),
            step_xy=P, step_deg=deg))
    return out


def _same(a, b):
    assert a.name == b.name and a.status == b.status and a.survivors == b.survivors
    for c in ("x", "y", "phi", "L", "theta_A", "theta_B", "k", "i", "j"):
        np.testing.assert_array_equal(getattr(a.group, c), getattr(b.group, c))


def test_side_by_side_equals_one_by_one():
    problems = _problems()
    one = [search(p, workers=1) for p in problems]
    seen = []
    many = search_many(problems, workers=2, progress=lambda d, t: seen.append((d, t)))
    assert [r.name for r in many] == [p.name for p in problems]
    for a, b in zip(one, many):
        _same(a, b)
    assert seen[-1] == (3, 3) and [d for d, _ in seen] == [1, 2, 3]
    for a, b in zip(one, search_many(problems, workers=1)):
        _same(a, b)


def test_keys_that_do_not_fit_together_run_one_by_one(monkeypatch):
    """Each key fits with its two workers (0.95 of the limit), two keys side by side would not
    (1.3): the keys then run one after the other, with the same results."""
    problems = _problems()
    limit = 2**30
    per_worker, cells = int(0.30 * limit), int(0.35 * limit) // 16

    def floor(problem, *, window=None, workers=1):
        return per_worker * workers + 16 * cells, cells, 1

    monkeypatch.setattr(memory, "memory_floor", floor)
    calls = []
    real = search
    monkeypatch.setattr("mhvcsp.search.search",
                        lambda p, **kw: calls.append(p.name) or real(p, **kw))
    many = search_many(problems, workers=2, max_memory=limit)
    assert calls == [p.name for p in problems]
    for a, p in zip(many, problems):
        _same(a, search(p, workers=1))
    calls.clear()
    search_many(problems, workers=2, max_memory=2 * limit)   # room for two: side by side
    assert calls == []


def test_first_refused_key_in_order_is_reported():
    problems = _problems()
    with pytest.raises(ResourceError, match="key 'k0'"):
        search_many(problems, workers=2, max_memory=1)


def test_bad_arguments():
    with pytest.raises(TypeError, match="KeyProblems"):
        search_many([object()])
    with pytest.raises(ValueError, match="workers"):
        search_many(_problems(), workers=0)


def test_groups_without_room_in_shared_memory_come_through_the_pipe(monkeypatch):
    from mhvcsp.search import handoff

    def full(group, folder):
        raise OSError(28, "No space left on device")

    problems = _problems()
    one = [search(p, workers=1) for p in problems]
    monkeypatch.setattr(handoff, "hand_over", full)   # inherited by the forked workers
    for a, b in zip(one, search_many(problems, workers=2)):
        _same(a, b)


def test_side_by_side_hands_over_the_preparation_when_asked():
    """With ``prepared`` every key run side by side comes back with the grid-independent part
    of its preparation (taken once); without, none; the results the same."""
    from mhvcsp.search import cascade

    problems = _problems()[:2]
    plain = search_many(problems, workers=2)
    kept = search_many(problems, workers=2, prepared=True)
    assert all(r.prepared is None for r in plain)
    for p, a, b in zip(problems, plain, kept):
        _same(a, b)
        shared = b.prepared.take()
        assert isinstance(shared, cascade.Shared) and b.prepared.take() is None
        assert shared.constraints == tuple(cascade.prepare(p).problem.constraints)
        assert [type(st).__name__ for st in shared.stages] == [
            "InteractionStage", "FidelityStage"]


def test_each_key_is_searched_once_side_by_side(monkeypatch, tmp_path):
    """Side by side on forked workers: every key is prepared exactly once, by one process."""
    import os

    from mhvcsp.search import cascade

    log = tmp_path / "prepared.txt"
    real = cascade.prepare

    def logged(problem, **kw):
        with open(log, "a") as fh:
            fh.write(f"{problem.name} {os.getpid()}\n")
        return real(problem, **kw)

    monkeypatch.setattr(cascade, "prepare", logged)   # inherited by the forked worker
    problems = _problems()
    many = search_many(problems, workers=2)
    monkeypatch.setattr(cascade, "prepare", real)
    rows = [line.split() for line in log.read_text().splitlines()]
    assert sorted(name for name, _ in rows) == ["k0", "k1", "k2"]
    for a, p in zip(many, problems):
        _same(a, search(p, workers=1))


def test_the_first_failing_key_in_script_order_is_raised(monkeypatch):
    """Keys that raise, in whichever process they ran: the first in script order is raised."""
    from mhvcsp.search import cascade

    real = cascade.prepare

    def failing(problem, **kw):
        if problem.name in ("k1", "k2"):
            raise ValueError(f"no good: {problem.name}")
        return real(problem, **kw)

    monkeypatch.setattr(cascade, "prepare", failing)
    with pytest.raises(ValueError, match="no good: k1"):
        search_many(_problems(), workers=2)
