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
