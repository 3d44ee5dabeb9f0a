"""`mhvcsp.choice.cycle.closable` against every triple of small random candidate sets."""
from __future__ import annotations

import numpy as np
import pytest

from mhvcsp.choice.cycle import (
    _SLACK, GroupIndex, Link, closable, closable_jointly, closes_any, closing_rows,
)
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


def _links_case(seed):
    """Two or three keys between the same two actors (each its own root and group, some with
    the first actor's, some with the second's rows asked about) around compositions of a few
    candidate pairs."""
    ef, es, root, group, steps = _case(seed)
    rng = np.random.default_rng(1000 + seed)
    keys = [(root, group, True)]
    for _ in range(int(rng.integers(1, 3))):
        r = np.r_[rng.normal(0, 0.2, 2), 1.0]
        first = bool(rng.integers(0, 2))
        f, s = (ef, es) if first else (es, ef)
        rel = compose_edits(invert_edit(f[rng.integers(0, len(f), 5)]),
                            s[rng.integers(0, len(s), 5)])
        pts = [[np.round(x / STEP) * STEP + rng.integers(-2, 3) * STEP,
                np.round(y / STEP) * STEP + rng.integers(-2, 3) * STEP,
                np.round(phi / SDEG) * SDEG + rng.integers(-1, 2) * SDEG]
               for (x, y), phi in zip(apply_edit(rel, r[:2]), wrap_deg360(rel[:, 0]))
               for _ in range(8)]
        keys.append((r, np.unique(np.array(pts), axis=0), first))
    return ef, es, keys, steps


def _brute_links(ef, es, keys, steps, extra=0.0):
    """(n_f, n_s) bool: the pairs (row of ef, row of es) that close every key (`_brute`); a
    key with ``first`` False has es's actor first."""
    out = np.ones((len(ef), len(es)), bool)
    for root, group, first in keys:
        b = _brute(ef, es, root, group, steps, extra) if first else \
            _brute(es, ef, root, group, steps, extra).transpose(1, 0, 2)
        out &= b.any(axis=2)
    return out


@pytest.mark.parametrize("seed", range(12))
def test_several_keys_close_jointly(seed):
    ef, es, keys, steps = _links_case(seed)
    brute = _brute_links(ef, es, keys, steps)
    opts = {"step_xy": STEP, "step_deg": SDEG, "steps": steps}
    # ef's rows asked about: a link is "first" when ef's actor is the key's first
    links = [Link(r[:2], GroupIndex(g), first) for r, g, first in keys]
    for j in range(min(len(es), 5)):          # exact, given one row of the other
        got = closing_rows(es[j], ef, links, **opts)
        assert np.array_equal(got, brute[:, j])
    for i in range(min(len(ef), 5)):
        got = closing_rows(ef[i], es, [lk.seen_from_other() for lk in links], **opts)
        assert np.array_equal(got, brute[i])
    assert np.array_equal(closes_any(ef, es, links, pairs=7, **opts), brute.any(axis=1))
    assert np.array_equal(closes_any(ef, es, links, pairs=7, prefilter=0, **opts),
                          brute.any(axis=1))   # the other side cut by closable_jointly first
    for cell in (None, 0.5 * STEP):
        loose = _brute_links(ef, es, keys, steps, extra=2 * _SLACK * (cell or STEP))
        got = closable_jointly(ef, es, links, cell=cell, **opts)
        assert not np.any(brute.any(axis=1) & ~got), cell       # a superset of joint rows
        assert not np.any(got & ~loose.any(axis=1)), cell        # of rows one row nearly closes
        got = closable_jointly(es, ef, [lk.seen_from_other() for lk in links], cell=cell, **opts)
        assert not np.any(brute.any(axis=0) & ~got), cell
        assert not np.any(got & ~loose.any(axis=0)), cell
    # the joint rows are fewer than those closing each key with some row of its own
    each = np.all([_brute_links(ef, es, [k], steps).any(axis=1) for k in keys], axis=0)
    assert not np.any(brute.any(axis=1) & ~each)
