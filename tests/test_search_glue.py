"""Compiled and sort-free helpers of the search stages against the obvious NumPy formulations."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mhvcsp.search import columns, interaction, kernels


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([np.uint8, np.int32, np.int64]),
       st.sampled_from([2, 40, 10**6]))
def test_unique_rows_inverse_equals_numpy_unique(seed, dtype, spread):
    rng = np.random.default_rng(seed)
    n, c = int(rng.integers(1, 300)), int(rng.integers(1, 4))
    top = min(spread, np.iinfo(dtype).max)
    rows = rng.integers(0, top, (n, c)).astype(dtype)
    got, inv = interaction.unique_rows_inverse(rows)
    want, want_inv = np.unique(rows, axis=0, return_inverse=True)
    assert got.dtype == rows.dtype
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(inv, want_inv.reshape(-1))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_restrict_columns_equals_mask(seed):
    rng = np.random.default_rng(seed)
    ncols, nc = int(rng.integers(1, 50)), int(rng.integers(0, 200))
    txy = rng.integers(-30, 30, (nc, 2))
    src = rng.integers(0, ncols, nc)
    part_of = np.where(rng.random(ncols) < 0.5, -1, rng.permutation(ncols))
    got_xy, got_src = kernels.restrict_columns(txy, src, part_of)
    keep = part_of[src] >= 0
    np.testing.assert_array_equal(got_xy, txy[keep].reshape(-1, 2))
    np.testing.assert_array_equal(got_src, part_of[src][keep])


def test_column_interior_of_a_square():
    """A 5 x 5 block of columns: the 3 x 3 inside are interior, the 16 around are not."""
    from mhvcsp.volumes.mhv import MHV

    ij = np.stack(np.meshgrid(np.arange(5), np.arange(5), indexing="ij"), -1).reshape(-1, 2)
    ijk = np.concatenate([ij, np.zeros((25, 1), int)], 1)
    m = MHV.from_occupancy(ijk, np.ones((25, 1), bool), pitch=0.01, facing=(1.0, 0.0))
    cols, interior = columns.column_interior(m)
    np.testing.assert_array_equal(cols, ij)
    np.testing.assert_array_equal(interior, ((ij >= 1) & (ij <= 3)).all(axis=1))
    assert len(columns.boundary_columns(m)) == 16


def test_prepared_is_immutable_and_every_stage_has_the_interface():
    """Every constraint kind becomes a `Stage`, in the applied order, and nothing of the prepared
    problem can be written after `prepare` (the maps included)."""
    import dataclasses

    import pytest

    from mhvcsp.constraints import Bounds, Fidelity, Interaction, KeyProblem, Visibility
    from mhvcsp.constraints.dictionary import interaction_type
    from mhvcsp.search import cascade
    from mhvcsp.search.stage import Stage
    from test_search import P, sword_pair

    A, B = sword_pair()
    prob = KeyProblem("imm", A, B, (
        Visibility(half_angle=40.0), Fidelity((("body", "body"), ("sword", "body"))),
        Bounds(L=(0.0, 0.2)),
        Interaction(interaction_type("lateral&lateral", "sometimes"), parts=("sword", "sword"))),
        step_xy=P, step_deg=90.0)
    prep = cascade.prepare(prob)
    assert prep.stage_names == ("window", "bounds", "interaction", "fidelity", "visibility")
    assert all(isinstance(st, Stage) for st in prep.stages)
    with pytest.raises(dataclasses.FrozenInstanceError):
        prep.windows = {}
    for mapping in (prep.windows, prep.b.tables, prep.b.maps):
        with pytest.raises(TypeError):
            mapping[0] = None
    for stage in prep.stages:
        with pytest.raises(dataclasses.FrozenInstanceError):
            stage.name = "other"
    before = [cascade.evaluate_rotation(prep, k) for k in prep.rotations]
    again = [cascade.evaluate_rotation(prep, k) for k in prep.rotations]
    for a, b in zip(before, again):
        assert a.counts == b.counts
        np.testing.assert_array_equal(a.i, b.i)
