"""`mhvcsp.choice.cycle.closable` against every triple of small random candidate sets."""
from __future__ import annotations

import numpy as np
import pytest

from mhvcsp.choice.cycle import _SLACK, closable
from mhvcsp.geometry.rigid import apply_edit, compose_edits, invert_edit, wrap_deg, wrap_deg360

STEP, SDEG = 0.01, 2.0


def _brute(ef, es, root, group, steps, extra=0.0):
    """(n_f, n_s, n_k) bool: every triple's composed pose within `steps` grid steps (as
    `choice.scene._close_cycle` measures it), the position radius widened by `extra` metres."""
    out = np.zeros((len(ef), len(es), len(group)), bool)
    for i, f in enumerate(ef):
        rel = compose_edits(invert_edit(np.broadcast_to(f, es.shape)), es)
        xy = apply_edit(rel, root[:2])
        phi = wrap_deg360(rel[:, 0])
        dxy = np.hypot(xy[:, None, 0] - group[None, :, 0], xy[:, None, 1] - group[None, :, 1])
        dphi = np.abs(wrap_deg(group[None, :, 2] - phi[:, None])) / SDEG
        radius = STEP * np.sqrt(np.maximum(steps ** 2 - dphi ** 2, 0.0)) + extra
        out[i] = (dphi <= steps + 1e-9) & (dxy <= radius + 1e-12)
    return out


def _case(seed):
    rng = np.random.default_rng(seed)
    steps = float(rng.choice([1.0, 1.5]))

    def grid_edits(n, spread):
        phi = rng.integers(-3, 4, n) * SDEG + rng.choice([0.0, 0.7])
        return np.column_stack([phi, rng.integers(-spread, spread + 1, (n, 2)) * STEP])

    ef = grid_edits(int(rng.integers(1, 40)), 6)
    es = grid_edits(int(rng.integers(1, 40)), 6)
    es[:, 1:] += rng.normal(0, 0.003, (len(es), 2))    # off the grid
    root = np.r_[rng.normal(0, 0.2, 2), 1.0]
    # the group: grid poses around compositions of some pairs, so that some triples close
    rel = compose_edits(invert_edit(ef[rng.integers(0, len(ef), 5)]),
                        es[rng.integers(0, len(es), 5)])
    pts = []
    for (x, y), phi in zip(apply_edit(rel, root[:2]), wrap_deg360(rel[:, 0])):
        for _ in range(8):
            pts.append([np.round(x / STEP) * STEP + rng.integers(-2, 3) * STEP,
                        np.round(y / STEP) * STEP + rng.integers(-2, 3) * STEP,
                        np.round(phi / SDEG) * SDEG + rng.integers(-1, 2) * SDEG])
    return ef, es, root, np.unique(np.array(pts), axis=0), steps


@pytest.mark.parametrize("seed", range(12))
def test_closable_given_one_edit_is_exact(seed):
    ef, es, root, group, steps = _case(seed)
    brute = _brute(ef, es, root, group, steps)
    for j in range(min(len(es), 4)):     # the second actor placed: the first's rows
        got = closable(ef, es[j:j + 1], root, group, step_xy=STEP, step_deg=SDEG, steps=steps)
        assert np.array_equal(got, brute[:, j].any(axis=1))
    for i in range(min(len(ef), 4)):     # the first actor placed: the second's rows
        got = closable(ef[i:i + 1], es, root, group, step_xy=STEP, step_deg=SDEG, steps=steps,
                       side="second")
        assert np.array_equal(got, brute[i].any(axis=1))


@pytest.mark.parametrize("seed", range(12))
def test_closable_jointly_keeps_every_closing_row_and_only_near_ones(seed):
    ef, es, root, group, steps = _case(seed)
    brute = _brute(ef, es, root, group, steps)
    for cell in (None, 0.5 * STEP, 3 * STEP):
        h = cell or STEP
        loose = _brute(ef, es, root, group, steps, extra=2 * _SLACK * h)
        for side, axes in (("first", (1, 2)), ("second", (0, 2))):
            got = closable(ef, es, root, group, step_xy=STEP, step_deg=SDEG, steps=steps,
                           side=side, cell=cell)
            assert not np.any(brute.any(axis=axes) & ~got), (side, cell)   # a superset
            assert not np.any(got & ~loose.any(axis=axes)), (side, cell)    # of near rows
