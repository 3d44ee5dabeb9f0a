"""`Cache.writing_behind`: entries written on a thread, the same files and values as `save`."""
from __future__ import annotations

import os

import numpy as np
import pytest

from mhvcsp.cache import Cache


def _arrays(n: int) -> dict:
    return {"a": np.arange(n, dtype=np.float64), "b": np.arange(n, dtype=np.int64)[::-1].copy()}


def test_entries_written_behind_equal_those_saved_at_once(tmp_path):
    now, behind = Cache(tmp_path / "now"), Cache(tmp_path / "behind")
    for k in range(5):
        now.save("search", f"k{k}", _arrays(1000 * (k + 1)))
    with behind.writing_behind():
        for k in range(5):
            behind.save("search", f"k{k}", _arrays(1000 * (k + 1)))
        # an entry still being written is read once it is written
        assert behind.load("search", "k4")["a"].tolist() == list(np.arange(5000.0))
    for k in range(5):
        x, y = now.load("search", f"k{k}"), behind.load("search", f"k{k}")
        assert x.keys() == y.keys() and all(np.array_equal(x[c], y[c]) and x[c].dtype == y[c].dtype
                                            for c in x)
    assert sorted(p.name for p in (tmp_path / "behind" / "search").iterdir()) == \
        [f"k{k}.npz" for k in range(5)]   # no temporary file left


def test_every_entry_is_written_on_exit_and_nesting_waits_outermost(tmp_path):
    cache = Cache(tmp_path)
    with cache.writing_behind():
        with cache.writing_behind():
            cache.save("mhv", "k", _arrays(200_000))
        assert cache._behind is not None   # the inner one did not end the writer
    assert cache._behind is None
    assert cache.load("mhv", "k")["b"][0] == 199_999


def test_a_failed_write_raises_on_exit(tmp_path):
    cache = Cache(tmp_path)
    (tmp_path / "mhv").write_text("a file where the folder should be")
    with pytest.raises(OSError), cache.writing_behind():
        cache.save("mhv", "k", _arrays(10))


def test_no_cache_and_a_forked_process_write_at_once(tmp_path):
    with Cache(None).writing_behind() as none:
        none.save("mhv", "k", _arrays(10))   # nothing, as without it
    cache = Cache(tmp_path)
    with cache.writing_behind():
        pid = os.fork()
        if pid == 0:   # the child has no writer thread: it writes before it returns
            cache.save("mhv", "child", _arrays(10))
            os._exit(0 if (tmp_path / "mhv" / "child.npz").exists() else 1)
        _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


def test_an_error_in_the_body_is_raised_after_the_writes_end(tmp_path):
    cache = Cache(tmp_path)
    with pytest.raises(KeyError), cache.writing_behind():
        for k in range(3):
            cache.save("mhv", f"k{k}", _arrays(100_000))
        raise KeyError("the body failed")
    assert cache._behind is None
    # what was written is whole; nothing half-written is left
    names = sorted(p.name for p in (tmp_path / "mhv").iterdir())
    assert all(not n.startswith(".") for n in names)
    for n in names:
        assert cache.load("mhv", n.removesuffix(".npz"))["a"].size == 100_000
