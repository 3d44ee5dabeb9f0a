"""The interaction dictionary and the tolerances."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mhvcsp.constraints.dictionary import (
    ALL_TYPES,
    LATERAL_MODES,
    TYPE_NAMES,
    TYPES,
    InteractionType,
    interaction_type,
)
from mhvcsp.volumes.surface import Label
from mhvcsp.errors import ScriptError
from mhvcsp.tolerances import Tolerances


def test_nine_ordered_names_and_eleven_entries():
    assert set(TYPES) == set(TYPE_NAMES)
    assert len(TYPE_NAMES) == 9
    pairs = {(t.a, t.b) for t in TYPES.values()}
    assert pairs == {(a, b) for a in Label for b in Label}
    assert len(ALL_TYPES) == 11
    assert {t.mode for t in ALL_TYPES if t.name == "lateral&lateral"} == set(LATERAL_MODES)
    for t in ALL_TYPES:
        assert t.description.startswith(t.label)
        assert len(t.description) > 30
        assert interaction_type(t.name, t.mode) == t


def test_swapped_exchanges_labels():
    assert TYPES["end&start"].swapped() == TYPES["start&end"]
    assert TYPES["end&lateral"].swapped() == TYPES["lateral&end"]
    assert TYPES["lateral&start"].swapped() == TYPES["start&lateral"]
    for t in ALL_TYPES:
        assert t.swapped().swapped() == t


def test_parsing_errors_suggest_the_fix():
    with pytest.raises(ScriptError, match="did you mean 'end&start'"):
        interaction_type("end&strat")
    with pytest.raises(ScriptError, match="needs mode"):
        interaction_type("lateral&lateral")
    with pytest.raises(ScriptError, match="did you mean 'never'"):
        interaction_type("lateral&lateral", "nevr")
    with pytest.raises(ScriptError, match="only applies"):
        interaction_type("end&end", "always")
    assert isinstance(ScriptError("x"), ValueError)
    assert interaction_type(" End&End ") == TYPES["end&end"]


def _scalar_reference(t: InteractionType, tas, tae, tbs, tbe, tau, e):
    """The dictionary table written out case by case."""
    end = tau - 1
    if t.mode in ("always", "sometimes"):
        return True
    if t.mode == "never":
        return tas > tbe - e
    ok_a = {"start": tas <= e, "end": tae >= end - e, "lateral": True}[t.a.value]
    ok_b = {"start": tbs <= e, "end": tbe >= end - e, "lateral": True}[t.b.value]
    return ok_a and ok_b


times = st.integers(0, 11).flatmap(lambda s: st.tuples(st.just(s), st.integers(s, 11)))


@settings(max_examples=200, deadline=None)
@given(a=times, b=times, e=st.integers(0, 3), which=st.integers(0, len(ALL_TYPES) - 1))
def test_pairs_ok_matches_the_table_and_swap(a, b, e, which):
    t = ALL_TYPES[which]
    tau = 12
    got = t.pairs_ok(np.array([a[0]]), np.array([a[1]]), np.array([b[0]]), np.array([b[1]]),
                     tau=tau, frames_tol=e)
    assert got.shape == (1,)
    assert bool(got[0]) == _scalar_reference(t, a[0], a[1], b[0], b[1], tau, e)
    if t.mode != "never":
        back = t.swapped().pairs_ok(b[0], b[1], a[0], a[1], tau=tau, frames_tol=e)
        assert bool(back) == bool(got[0])


def test_pairs_ok_vectorised_and_per_frame():
    t = TYPES["end&end"]
    ok = t.pairs_ok([0, 9, 8], [9, 9, 8], [0, 0, 0], [9, 8, 9], tau=10, frames_tol=0)
    assert ok.tolist() == [True, False, False]
    ok = t.pairs_ok([0, 9, 8], [9, 9, 8], [0, 0, 0], [9, 8, 9], tau=10, frames_tol=1)
    assert ok.tolist() == [True, True, True]
    always = interaction_type("lateral&lateral", "always")
    assert always.per_frame and not TYPES["end&end"].per_frame
    assert always.pairs_ok([5], [5], [0], [0], tau=10).all()
    never = interaction_type("lateral&lateral", "never")
    assert not never.per_frame
    assert never.pairs_ok([5, 5], [9, 9], [0, 0], [4, 5], tau=10).tolist() == [True, False]
    assert never.pairs_ok([5], [9], [0], [5], tau=10, frames_tol=1).tolist() == [True]


@pytest.mark.parametrize("contact, count", [(0.0, 1), (None, 7), (0.01, 7), (0.0142, 19),
                                            (0.0174, 27), (0.02, 33)])
def test_contact_offsets_counts(contact, count):
    off = Tolerances(contact=contact).contact_offsets(0.01)
    assert off.dtype == np.int32 and off.shape == (count, 3)
    assert [0, 0, 0] in off.tolist()
    order = np.lexsort((off[:, 2], off[:, 1], off[:, 0]))
    assert np.array_equal(order, np.arange(len(off)))
    # closed ball: exactly the offsets within e_c / p
    r = (0.01 if contact is None else contact) / 0.01
    assert np.all((off.astype(float) ** 2).sum(1) <= r * r + 1e-9)


def test_tolerances_validate():
    with pytest.raises(ValueError, match="whole number"):
        Tolerances(frames=1.5)
    with pytest.raises(ValueError, match=">= 0"):
        Tolerances(frames=-1)
    with pytest.raises(ValueError, match="metres"):
        Tolerances(contact=-0.01)
    assert Tolerances().contact_radius(0.02) == 0.02
