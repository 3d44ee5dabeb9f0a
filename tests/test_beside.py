"""`mhvcsp.parallel.beside`: one forked process beside the caller (the demo's viewer and plots
while it renders)."""
from __future__ import annotations

import os
import threading
import time

import pytest

from mhvcsp.errors import ScriptError
from mhvcsp.parallel import beside


def _count(lock, n, report):
    """Steps 0..n of stage "count"; returns (pid, n squared)."""
    with lock:   # a lock does not pickle: it can only have been inherited
        for done in range(n + 1):
            report("count", done, n)
    return os.getpid(), n * n


def test_the_value_comes_back_and_the_progress_on_this_side():
    seen = []
    with beside(_count, (threading.Lock(), 5), lambda *step: seen.append(step)) as result:
        pid, value = result()
    assert value == 25 and pid != os.getpid()
    assert seen == [("count", d, 5) for d in range(6)]


def test_one_worker_runs_it_here():
    with beside(_count, (threading.Lock(), 3), workers=1) as result:
        assert result() == (os.getpid(), 9)


def _fail(report):
    raise ScriptError("key[1].A: frames 9..3 are reversed; give start < stop")


def test_its_error_is_raised_here():
    with beside(_fail) as result, pytest.raises(ScriptError, match=r"key\[1\]\.A"):
        result()


def _sleep(pids, report):
    time.sleep(60)


def test_an_error_here_kills_it_at_once():
    import psutil

    t0 = time.monotonic()
    with pytest.raises(ValueError), beside(_sleep, ([],)):
        child = psutil.Process().children()[0]
        raise ValueError("the body failed")
    assert time.monotonic() - t0 < 10
    assert not child.is_running() or child.status() == psutil.STATUS_ZOMBIE


def _claim_all(claims, report):
    return [n for n in claims.names if claims.claim(n)]


def test_claims_are_taken_once_between_the_two_processes():
    from mhvcsp.parallel import Claims

    claims = Claims(["a", "b", "c", "d"])
    assert claims.claim("b")
    with beside(_claim_all, (claims,)) as result:
        theirs = result()
    mine = [n for n in claims.names if claims.claim(n)]
    assert sorted(theirs + mine) == ["a", "c", "d"] and not set(theirs) & set(mine)
    assert theirs == ["a", "c", "d"]   # they ran to the end before we asked again
