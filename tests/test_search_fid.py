"""The signature-and-tile fidelity kernel (`mhvcsp.search.fidelity`) against the plain kernel."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mhvcsp.volumes.mhv import MHV
from mhvcsp.search import columns, fidelity, kernels

P = 0.01


def _random_case(seed: int, tall: bool, wide: int = 1):
    """A and B with random voxels and frames, B placed by an arbitrary column map; `wide`
    scales the footprints (B's spans several supertiles of `fidelity.TILE` at 3)."""
    rng = np.random.default_rng(seed)
    tau = int(rng.integers(1, 100))
    zspan = 150 if tall else 9
    na, nb = 400 * wide * wide, 300 * wide * wide
    a_ijk = np.unique(np.stack([rng.integers(0, 9 * wide, na), rng.integers(0, 9 * wide, na),
                                rng.integers(0, zspan, na)], 1), axis=0)
    a_ijk = a_ijk[:int(rng.integers(1, len(a_ijk) + 1))]
    a = MHV.from_occupancy(a_ijk, rng.random((len(a_ijk), tau)) < rng.uniform(0.05, 0.6),
                           pitch=P, facing=(1.0, 0.0))
    b_ijk = np.unique(np.stack([rng.integers(-3 * wide, 7 * wide, nb),
                                rng.integers(-3 * wide, 7 * wide, nb),
                                rng.integers(-5, zspan + 5, nb)], 1), axis=0)
    b_ijk = b_ijk[:int(rng.integers(1, len(b_ijk) + 1))]
    b_occ = rng.random((len(b_ijk), tau)) < rng.uniform(0.05, 0.6)
    b_occ[0, 0] = True       # B has at least one column (a placement copies one)
    b = MHV.from_occupancy(b_ijk, b_occ, pitch=P, facing=(1.0, 0.0))
    cols = columns.columns_of(b, None)
    ncols = len(cols.col_start) - 1
    # an arbitrary placement: distinct target columns, each copying some source column
    side = np.arange(-4 * wide, 9 * wide)
    grid = np.stack(np.meshgrid(side, side, indexing="ij"), -1)
    grid = grid.reshape(-1, 2)
    nt = int(rng.integers(1, len(grid) + 1))
    txy = np.ascontiguousarray(np.sort(rng.choice(len(grid), nt, replace=False)))
    txy = np.ascontiguousarray(grid[txy], dtype=np.int64)
    src = rng.integers(0, ncols, nt).astype(np.int64)
    cand = rng.integers(-8 * wide, 8 * wide, (80, 2)).astype(np.int64)
    if rng.random() < 0.5:  # sorted, as the cascade hands them: the last clash is retried
        cand = cand[np.lexsort((cand[:, 1], cand[:, 0]))]
    return a, cols, txy, src, cand


def _new(ff, cols, txy, src, cand, s):
    b_lo, b_src, image, tiles, extent, sup, sup_extent = fidelity.placed_signatures(
        txy, src, ff.b_sig, fidelity.TILE)
    return fidelity.verify(cand, s, b_lo - ff.org[:2], image, tiles, extent, sup, sup_extent,
                           b_src, ff.b_colf, ff.b_layers, ff.a_sig, ff.a_win, ff.a_win2,
                           ff.a_index, ff.a_cf, ff.a_layers)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 2), st.booleans(), st.sampled_from([1, 3]))
def test_verify_equals_plain_kernel(seed, s, tall, wide):
    a, cols, txy, src, cand = _random_case(seed, tall, wide)
    ff = fidelity.fidelity_field(a, None, None, cols)
    plain = kernels.verify_fidelity(cand, txy, src, cols.col_start, cols.vz, cols.vf, ff.field,
                                    ff.zlo, ff.zhi, ff.org, s)
    np.testing.assert_array_equal(_new(ff, cols, txy, src, cand, s), plain)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_supertiles_are_the_or_of_their_tiles(seed):
    """`placed_signatures`: every placed column's source and signature at its place in the
    box, nothing elsewhere; tiles and supertiles are the ORs of the image over their squares of
    `fidelity.TILE` and twice that, and the extents bound their non-zero entries."""
    _, cols, txy, src, _ = _random_case(seed, False, 3)
    b_sig = np.random.default_rng(seed).integers(0, 2**63, len(cols.col_start) - 1,
                                                 dtype=np.uint64)
    lo, b_src, image, tiles, extent, sup, sup_extent = fidelity.placed_signatures(
        txy, src, b_sig, fidelity.TILE)
    assert lo.tolist() == txy.min(axis=0).tolist()
    assert b_src.shape == tuple(txy.max(axis=0) - lo + 1)
    want_src = np.full(b_src.shape, -1, dtype=np.int64)
    want_src[txy[:, 0] - lo[0], txy[:, 1] - lo[1]] = src
    np.testing.assert_array_equal(b_src, want_src)
    np.testing.assert_array_equal(image, np.where(want_src >= 0, b_sig[want_src], 0))
    for blocks, ext, side in ((tiles, extent, fidelity.TILE), (sup, sup_extent,
                                                               2 * fidelity.TILE)):
        for t in range(blocks.shape[0]):
            for u in range(blocks.shape[1]):
                block = image[t * side:(t + 1) * side, u * side:(u + 1) * side]
                assert int(blocks[t, u]) == int(np.bitwise_or.reduce(block.reshape(-1),
                                                                     initial=0))
            nz = np.flatnonzero(blocks[t])
            if len(nz):
                assert ext[t].tolist() == [nz[0], nz[-1]]
            else:
                assert ext[t, 0] > ext[t, 1]


def _brute_signatures(occ_zt: np.ndarray, bz: int, bt: int, ntb: int) -> int:
    sig = 0
    for z, t in zip(*np.nonzero(occ_zt)):
        sig |= 1 << int((z // bz) * ntb + t // bt)
    return sig


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_signatures_and_window(seed):
    a, cols, _, _, _ = _random_case(seed, bool(seed & 1))
    ff = fidelity.fidelity_field(a, None, None, cols)
    nx, ny, nz, _ = ff.field.shape
    bz, bt, nzb, ntb = fidelity.signature_blocks(nz, a.tau)
    assert nzb * ntb <= 64 and nzb * bz >= nz and ntb * bt >= a.tau
    occ = a.occupancy
    want = np.zeros((nx, ny), dtype=object)
    rel = a.ijk.astype(np.int64) - ff.org
    for x in range(nx):
        for y in range(ny):
            sel = (rel[:, 0] == x) & (rel[:, 1] == y)
            zt = np.zeros((nz, a.tau), dtype=bool)
            zt[rel[sel, 2]] = occ[sel]
            want[x, y] = _brute_signatures(zt, bz, bt, ntb)
    np.testing.assert_array_equal(ff.a_sig.astype(object), want)
    # the dense field's columns give the same signatures, and A's column tables are the field's
    np.testing.assert_array_equal(fidelity.column_signatures(ff.field, a.tau), ff.a_sig)
    present = ff.field.any(axis=3)
    np.testing.assert_array_equal(ff.zhi >= 0, present.any(axis=2))
    for x, y in zip(*np.nonzero(present.any(axis=2))):
        zs = np.flatnonzero(present[x, y])
        assert (ff.zlo[x, y], ff.zhi[x, y]) == (zs[0], zs[-1])
        assert int(ff.a_colz[x, y, 0]) == sum(1 << int(z) for z in zs if z < 64)
        np.testing.assert_array_equal(ff.a_colf[x, y],
                                      np.bitwise_or.reduce(ff.field[x, y], axis=0))
        c = ff.a_index[x, y]
        np.testing.assert_array_equal(ff.a_cf[c], ff.a_colf[x, y])
        for t in range(a.tau):
            on = [z for z in zs if (int(ff.field[x, y, z, t // 64]) >> (t % 64)) & 1]
            assert int(ff.a_layers[c, t, 0]) == sum(1 << int(z) for z in on if z < 64)
        # the last row: the column's layers over all frames, what `_pair_clash` tests first
        np.testing.assert_array_equal(ff.a_layers[c, a.tau], ff.a_colz[x, y])
    assert ff.a_layers.shape[1] == ff.b_layers.shape[1] == a.tau + 1
    np.testing.assert_array_equal(ff.b_layers[:, a.tau], ff.b_colz)
    np.testing.assert_array_equal(ff.b_layers[:, a.tau], np.bitwise_or.reduce(
        ff.b_layers[:, :a.tau], axis=1))
    assert sorted(ff.a_index[ff.a_index >= 0].tolist()) == list(range(len(ff.a_cf)))
    ncols = len(cols.col_start) - 1
    for c in range(ncols):
        zt = np.zeros((nz, a.tau), dtype=bool)
        for v in range(cols.col_start[c], cols.col_start[c + 1]):
            z = int(cols.vz[v]) - int(ff.org[2])
            if 0 <= z < nz:
                bits = [int(w) for w in cols.vf[v]]
                zt[z] = [(bits[t // 64] >> (t % 64)) & 1 for t in range(a.tau)]
        assert int(ff.b_sig[c]) == _brute_signatures(zt, bz, bt, ntb)
    tile = 1 + seed % 4
    win = fidelity.window_or(ff.a_sig, tile)
    p = tile - 1
    for x in range(-p, nx):
        for y in range(-p, ny):
            block = ff.a_sig[max(x, 0):x + tile, max(y, 0):y + tile]
            assert int(win[x + p, y + p]) == int(np.bitwise_or.reduce(block.reshape(-1),
                                                                      initial=0))


def test_known_clash_and_miss():
    """Two unit columns: a clash exactly where A's and B's voxel meet at a common frame."""
    tau = 3
    a = MHV.from_occupancy(np.array([[0, 0, 5], [0, 0, 6]]), np.array([[1, 0, 0], [0, 0, 1]],
                           bool), pitch=P, facing=(1.0, 0.0))
    b = MHV.from_occupancy(np.array([[0, 0, 5], [0, 0, 6]]), np.array([[0, 1, 1], [1, 0, 0]],
                           bool), pitch=P, facing=(1.0, 0.0))
    assert a.tau == b.tau == tau
    cols = columns.columns_of(b, None)
    ff = fidelity.fidelity_field(a, None, None, cols)
    txy = np.zeros((1, 2), np.int64)
    src = np.zeros(1, np.int64)
    cand = np.array([[0, 0], [1, 0], [0, -1]], np.int64)
    # layer 5: A at frame 0, B at 1-2; layer 6: A at frame 2, B at 0: never the same frame
    np.testing.assert_array_equal(_new(ff, cols, txy, src, cand, 1), [True, True, True])
    b2 = MHV.from_occupancy(np.array([[0, 0, 6]]), np.array([[0, 0, 1]], bool), pitch=P,
                            facing=(1.0, 0.0))
    cols2 = columns.columns_of(b2, None)
    ff2 = fidelity.fidelity_field(a, None, None, cols2)
    np.testing.assert_array_equal(_new(ff2, cols2, txy, src, cand, 1), [False, True, True])


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_field_like_another_equals_fresh(seed, tall):
    """A field made `like` one of the same A part against other B columns (the stage's pairs
    that share A's part) has every table of a field made afresh."""
    import dataclasses

    a, cols, *_ = _random_case(seed, tall)
    other = columns.columns_of(a, None)      # other columns, the same frames
    fresh = fidelity.fidelity_field(a, "p", "q", cols)
    like = fidelity.fidelity_field(a, "p", "q", cols,
                                   like=fidelity.fidelity_field(a, "p", "r", other))
    assert (like.a_part, like.b_part) == ("p", "q")
    for f in dataclasses.fields(fresh):
        v = getattr(fresh, f.name)
        if isinstance(v, np.ndarray):
            np.testing.assert_array_equal(getattr(like, f.name), v, err_msg=f.name)


@pytest.mark.parametrize("tau", [1, 7, 8, 64, 65])
def test_signature_blocks_cover(tau):
    for nz in (1, 5, 63, 180, 1000):
        bz, bt, nzb, ntb = fidelity.signature_blocks(nz, tau)
        assert nzb * ntb <= 64
        assert (nz - 1) // bz < nzb and (tau - 1) // bt < ntb


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_dense_or_ors_repeated_cells(seed, repeat):
    """`kernels.dense_or`: each cell holds the OR of the values given for it (cells given once,
    sorted, as an MHV's voxels, or repeated and in any order)."""
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 5)), int(rng.integers(1, 5)), int(rng.integers(1, 5)))
    lo = rng.integers(-3, 3, 3)
    n = int(rng.integers(0, 30))
    rel = np.stack([rng.integers(0, m, n) for m in shape], 1).astype(np.int64)
    if not repeat:
        rel = np.unique(rel, axis=0)
    values = rng.integers(0, 2**63, (len(rel), 2), dtype=np.int64).astype(np.uint64)
    got = kernels.dense_or(rel + lo, values, lo, shape)
    want = np.zeros(shape + (2,), dtype=np.uint64)
    for (x, y, z), v in zip(rel.tolist(), values):
        want[x, y, z] |= v
    np.testing.assert_array_equal(got, want)
