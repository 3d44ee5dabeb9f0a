"""Temporal normalisation and the shared timeline (METHOD.md section 1)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mhvcsp.errors import SegmentError
from mhvcsp.timeline import Timeline, build_timeline, normalise


@pytest.mark.parametrize("length, tau, expected", [
    (10, 4, [0, 2, 5, 7]),        # floor(m * 10 / 4)
    (7, 3, [0, 2, 4]),
    (9, 5, [0, 1, 3, 5, 7]),
    (4, 4, [0, 1, 2, 3]),         # equal lengths keep every frame
    (1, 1, [0]),
    (6, 1, [0]),                  # length 1: the first frame
    (5, 0, []),                   # tau 0: nothing kept
    (0, 0, []),
])
def test_normalise_worked_examples(length, tau, expected):
    assert normalise(length, tau).tolist() == expected


def test_normalise_rejects_stretching():
    with pytest.raises(ValueError):
        normalise(3, 4)


def _worked():
    # A: 30 frames, keys [5,12) and [15,20); B: 30 frames, keys [4,14) and [20,29)
    return build_timeline([(5, 12), (15, 20)], [(4, 14), (20, 29)], 30, 30, ["hit", "dodge"])


def test_segments_of_worked_example():
    tl = _worked()
    kinds = [(s.kind, s.name, s.source["A"], s.source["B"], s.start, s.length)
             for s in tl.segments]
    assert kinds == [
        ("transitional", "T0", (0, 5), (0, 4), 0, 4),
        ("key", "hit", (5, 12), (4, 14), 4, 7),
        ("transitional", "T1", (12, 15), (14, 20), 11, 3),
        ("key", "dodge", (15, 20), (20, 29), 14, 5),
        ("transitional", "T2", (20, 30), (29, 30), 19, 1),
    ]
    assert tl.n_frames == 20
    assert [s.name for s in tl.keys] == ["hit", "dodge"]
    assert [s.name for s in tl.transitionals] == ["T0", "T1", "T2"]


def test_source_frames_of_worked_example():
    tl = _worked()
    # T0: A 5 -> 4 frames: floor(m*5/4) = 0,1,2,3; B keeps 0..3
    # hit: A keeps 5..11; B 10 -> 7: 4 + floor(m*10/7) = 4,5,6,8,9,11,12
    # T1: A keeps 12,13,14; B 6 -> 3: 14 + 0,2,4
    # dodge: A keeps 15..19; B 9 -> 5: 20 + floor(m*9/5) = 20,21,23,25,27
    # T2 (after the last key, to the end): A 10 -> 1: 20; B keeps 29
    assert tl.source["A"].tolist() == [0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14,
                                       15, 16, 17, 18, 19, 20]
    assert tl.source["B"].tolist() == [0, 1, 2, 3, 4, 5, 6, 8, 9, 11, 12, 14, 16, 18,
                                       20, 21, 23, 25, 27, 29]
    assert tl.to_list()[5] == {"A": 6, "B": 5}
    with pytest.raises(ValueError):
        tl.source["A"][0] = 3  # read-only


def test_segment_of():
    tl = _worked()
    assert tl.segment_of(0).name == "T0"
    assert tl.segment_of(4).name == "hit"
    assert tl.segment_of(10).name == "hit"
    assert tl.segment_of(11).name == "T1"
    assert tl.segment_of(19).name == "T2"
    with pytest.raises(IndexError):
        tl.segment_of(20)
    assert tl.key("dodge").start == 14 and tl.key(0).name == "hit"


def test_equal_lengths_keep_everything():
    tl = build_timeline([(3, 8)], [(3, 8)], 12, 12)
    assert tl.source["A"].tolist() == list(range(12))
    assert tl.source["B"].tolist() == list(range(12))
    assert tl.keys[0].name == "key0"


def test_b_longer_and_a_longer_are_mirror_images():
    ab = build_timeline([(0, 4)], [(0, 10)], 4, 10)
    ba = build_timeline([(0, 10)], [(0, 4)], 10, 4)
    assert ab.source["A"].tolist() == ba.source["B"].tolist() == [0, 1, 2, 3]
    assert ab.source["B"].tolist() == ba.source["A"].tolist() == [0, 2, 5, 7]


def test_adjacent_keys_and_keys_at_the_ends_give_empty_transitionals():
    tl = build_timeline([(0, 3), (3, 6)], [(0, 4), (4, 8)], 6, 8)
    assert [s.length for s in tl.transitionals] == [0, 0, 0]
    assert tl.n_frames == 6
    assert tl.source["B"].tolist() == [0, 1, 2, 4, 5, 6]


def test_one_sided_empty_transitional_vanishes():
    # A has 4 frames between its keys, B none: tau = 0, A's frames 3..6 are dropped
    tl = build_timeline([(0, 3), (7, 9)], [(0, 3), (3, 5)], 9, 5)
    t1 = tl.transitionals[1]
    assert (t1.source["A"], t1.source["B"], t1.length) == ((3, 7), (3, 3), 0)
    assert tl.source["A"].tolist() == [0, 1, 2, 7, 8]
    assert tl.segment_of(3).name == "key1"


def test_length_one_key():
    tl = build_timeline([(4, 5)], [(2, 9)], 6, 10)
    key = tl.keys[0]
    assert key.length == 1
    assert key.frames["A"].tolist() == [4] and key.frames["B"].tolist() == [2]


@pytest.mark.parametrize("a, b, n_a, n_b, text", [
    ([(0, 3)], [], 5, 5, "pairs"),
    ([(3, 2)], [(0, 2)], 5, 5, "reversed"),
    ([(0, 3)], [(0, 6)], 5, 5, "beyond"),
    ([(0, 3), (2, 4)], [(0, 1), (1, 2)], 5, 5, "overlaps"),
    ([(0, 3)], [(0, 3)], 0, 5, "positive"),
])
def test_bad_ranges(a, b, n_a, n_b, text):
    with pytest.raises(SegmentError, match=text):
        build_timeline(a, b, n_a, n_b)


def test_from_script_needs_counts():
    from mhvcsp.inputs.script import parse_script

    script = parse_script({
        "actors": {"A": {"frames": "A"}, "B": {"frames": "B"}},
        "key": [{"A": [1, 4], "B": [2, 8], "type": "end&end", "name": "k"}],
    }, base_dir="/tmp")
    with pytest.raises(SegmentError, match="check_inputs"):
        Timeline.from_script(script)
    tl = Timeline.from_script(script, 6, 10)
    assert tl.key("k").frames["B"].tolist() == [2, 4, 6]


@st.composite
def _layouts(draw):
    k = draw(st.integers(0, 4))
    out = {}
    for actor in "AB":
        cuts = sorted(draw(st.lists(st.integers(0, 60), min_size=2 * k, max_size=2 * k)))
        ranges, ok = [], True
        for i in range(k):
            s, e = cuts[2 * i], cuts[2 * i + 1]
            if e <= s:
                e = s + 1
            if ranges and s < ranges[-1][1]:
                s = ranges[-1][1]
                e = max(e, s + 1)
            ranges.append((s, e))
        n = (ranges[-1][1] if ranges else 1) + draw(st.integers(0, 5))
        out[actor] = (ranges, n)
    return out


@settings(max_examples=150, deadline=None)
@given(_layouts())
def test_timeline_properties(layout):
    (ra, na), (rb, nb) = layout["A"], layout["B"]
    tl = build_timeline(ra, rb, na, nb)
    assert len(tl.segments) == 2 * len(ra) + 1
    assert tl.n_frames == sum(s.length for s in tl.segments)
    for actor, n in (("A", na), ("B", nb)):
        src = tl.source[actor]
        assert len(src) == tl.n_frames
        assert np.all(np.diff(src) > 0)  # strictly increasing: no frame shown twice
        assert src.size == 0 or (src[0] >= 0 and src[-1] < n)
    cursor = {"A": 0, "B": 0}
    for seg in tl.segments:
        la, lb = seg.source_length("A"), seg.source_length("B")
        assert seg.length == min(la, lb)
        for actor in "AB":
            s, e = seg.source[actor]
            assert s == cursor[actor]  # segments tile each capture
            cursor[actor] = e
            f = seg.frames[actor]
            assert np.all((f >= s) & (f < e))
            if seg.source_length(actor) == seg.length:  # the shorter keeps all
                assert f.tolist() == list(range(s, e))
            assert np.array_equal(tl.source[actor][seg.start:seg.stop], f)
    assert cursor == {"A": na, "B": nb}
