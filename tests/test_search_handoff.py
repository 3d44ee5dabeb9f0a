"""Solution groups handed from a worker to its parent through shared memory."""
import os

import numpy as np
import pytest

from mhvcsp.search import SolutionGroup
from mhvcsp.search.handoff import hand_over, handoff_folder, take_over


def _group(n: int, seed: int = 0) -> SolutionGroup:
    rng = np.random.default_rng(seed)
    f = [rng.normal(size=n) for _ in range(6)]
    k, i, j = (np.sort(rng.integers(-9, 9, n)) for _ in range(3))
    return SolutionGroup(*f, k=k, i=i, j=j)


@pytest.mark.parametrize("n", [0, 1, 1000])
def test_round_trip_is_exact_and_leaves_no_file(n):
    g = _group(n)
    with handoff_folder() as folder:
        handed = hand_over(g, folder)
        assert os.path.exists(handed.path)
        back = take_over(handed)
        assert not os.path.exists(handed.path)
        assert os.listdir(folder) == []
    assert len(back) == n
    for name in ("x", "y", "phi", "L", "theta_A", "theta_B", "k", "i", "j"):
        a, b = getattr(g, name), getattr(back, name)
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    if n:
        back.x[0] = 1.5          # writable, copy-on-write: nothing else changes
        assert back.x[0] == 1.5 and g.x[0] != 1.5


def test_folder_removed_with_what_a_failed_worker_left():
    with handoff_folder() as folder:
        hand_over(_group(10), folder)
    assert not os.path.exists(folder)


def test_object_round_trip_keeps_values_alignment_and_read_only():
    from mhvcsp.search.handoff import _ALIGN, hand_over_object, take_over_object

    ro = np.arange(7, dtype=np.int64)
    ro.setflags(write=False)
    obj = {"a": np.arange(13, dtype=np.uint8), "b": (np.linspace(0, 1, 5), ro),
           "strided": np.arange(20.0)[::3], "name": "key", "empty": np.zeros((0, 2), np.int64)}
    with handoff_folder() as folder:
        handed = hand_over_object(obj, folder)
        back = take_over_object(handed)
        assert os.listdir(folder) == []
    assert back["name"] == "key"
    for got, want in ((back["a"], obj["a"]), (back["b"][0], obj["b"][0]), (back["b"][1], ro),
                      (back["strided"], obj["strided"]), (back["empty"], obj["empty"])):
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
    # out-of-band arrays start at a multiple of _ALIGN (numba types unaligned arrays apart)
    for arr in (back["a"], back["b"][0], back["b"][1]):
        assert arr.ctypes.data % _ALIGN == 0
    assert not back["b"][1].flags.writeable and back["a"].flags.writeable
    back["a"][0] = 99            # copy-on-write: the original is untouched
    assert obj["a"][0] == 0
