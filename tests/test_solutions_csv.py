"""solutions/NAME.csv: the fast writer gives the bytes of the plain csv.writer + repr writer."""
from __future__ import annotations

import csv

import numpy as np
from hypothesis import given, settings, strategies as st

from mhvcsp.search.result import SOLUTION_COLUMNS, SolutionGroup


def _plain(group: SolutionGroup, path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(SOLUTION_COLUMNS)
        for row in zip(*(getattr(group, c) for c in SOLUTION_COLUMNS)):
            writer.writerow([repr(float(v)) for v in row])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(0, 300), levels=st.integers(1, 400))
def test_fast_writer_matches_plain_writer(tmp_path_factory, seed, n, levels):
    rng = np.random.default_rng(seed)
    grid = rng.integers(0, levels, (n, 3)) * np.array([0.01, 0.01, 2.0]) + [1.234, -0.5, 0.0]
    free = rng.normal(size=(n, 3)) * 100
    free[rng.random((n, 3)) < 0.1] = -0.0          # signed zeros must survive
    free[rng.random((n, 3)) < 0.05] = 0.0
    group = SolutionGroup(*grid.T, *free.T)
    d = tmp_path_factory.mktemp("csv")
    group.to_csv(d / "fast.csv")
    _plain(group, d / "plain.csv")
    assert (d / "fast.csv").read_bytes() == (d / "plain.csv").read_bytes()
    back = SolutionGroup.from_csv(d / "fast.csv")
    for c in SOLUTION_COLUMNS:
        np.testing.assert_array_equal(np.signbit(getattr(back, c)), np.signbit(getattr(group, c)))
        np.testing.assert_array_equal(getattr(back, c), getattr(group, c))


def test_fast_writer_across_chunks_with_dt(tmp_path):
    """More rows than one chunk of the writer (65536), a dt column: the plain writer's bytes."""
    rng = np.random.default_rng(7)
    n = 65536 + 7
    grid = rng.integers(0, 50, (n, 3)) * np.array([0.01, 0.01, 2.0]) + [1.234, -0.5, 0.0]
    free = rng.normal(size=(n, 3)) * 100
    free[::9] = -0.0
    group = SolutionGroup(*grid.T, *free.T)
    dt = rng.integers(-3, 4, n)
    group.to_csv(tmp_path / "fast.csv", dt=dt)
    with open(tmp_path / "plain.csv", "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(SOLUTION_COLUMNS + ("dt",))
        for row, d in zip(zip(*(getattr(group, c) for c in SOLUTION_COLUMNS)), dt.tolist()):
            writer.writerow([repr(float(v)) for v in row] + [str(d)])
    assert (tmp_path / "fast.csv").read_bytes() == (tmp_path / "plain.csv").read_bytes()
