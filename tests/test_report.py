"""Report plots: the scatter thinning keeps what a scatter of every point shows."""
import numpy as np

from mhvcsp.report import _visible


def _cells(x, y, cells):
    ix = np.minimum(((x - x.min()) * (cells / (x.max() - x.min()))).astype(np.int64), cells)
    iy = np.minimum(((y - y.min()) * (cells / (y.max() - y.min()))).astype(np.int64), cells)
    return list(zip(ix.tolist(), iy.tolist()))


def test_visible_keeps_the_last_point_of_each_cell_and_the_box_edges():
    rng = np.random.default_rng(3)
    x = np.round(rng.normal(size=5000), 2)
    y = rng.uniform(-1.0, 2.0, size=5000) ** 3
    keep = _visible(x, y, cells=50)
    assert np.all(np.diff(keep) > 0)  # ascending: the kept points draw in their old order
    cell = _cells(x, y, 50)
    last = {}
    for i, c in enumerate(cell):  # the obvious way: the point drawn last in each cell
        last[c] = i
    expected = set(last.values()) | {int(x.argmin()), int(x.argmax()), int(y.argmin()), int(y.argmax())}
    assert set(keep.tolist()) == expected
    assert len(keep) < len(x) // 2


def test_visible_keeps_every_point_of_a_small_group():
    x = np.arange(10.0)
    assert _visible(x, x, cells=600).tolist() == list(range(10))
