"""Temporal normalisation and the shared timeline (METHOD.md section 1)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mhvcsp.errors import SegmentError
from mhvcsp.timeline import Timeline, build_scene_timeline, build_timeline, normalise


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
        ranges = []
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


# ---------------------------------------------------------------------------------------
# multi-party timelines (issue 18)
# ---------------------------------------------------------------------------------------

@settings(max_examples=150, deadline=None)
@given(_layouts())
def test_scene_timeline_of_two_actors_is_the_pair_timeline(layout):
    (ra, na), (rb, nb) = layout["A"], layout["B"]
    pair = build_timeline(ra, rb, na, nb)
    scene = build_scene_timeline([(("A", "B"), a, b) for a, b in zip(ra, rb)], {"A": na, "B": nb})
    assert scene.n_frames == pair.n_frames
    for a in "AB":
        assert np.array_equal(scene.source[a], pair.source[a])
    for s, p in zip(scene.segments, pair.segments, strict=True):
        assert (s.kind, s.index, s.name, s.start, s.length, s.source, s.between) == \
               (p.kind, p.index, p.name, p.start, p.length, p.source, p.between)
        for a in "AB":
            assert np.array_equal(s.frames[a], p.frames[a])


def _three_actor_worked():
    # A 40 frames, B 30, C 50; keys: ab A[5,15) B[4,10); bc B[14,20) C[10,30); ac A[20,25) C[32,40)
    return build_scene_timeline([(("A", "B"), (5, 15), (4, 10)),
                                 (("B", "C"), (14, 20), (10, 30)),
                                 (("A", "C"), (20, 25), (32, 40))],
                                {"A": 40, "B": 30, "C": 50}, ["ab", "bc", "ac"])


def test_three_actor_worked_example():
    tl = _three_actor_worked()
    # pieces: T0 = min(A 5, B 4) = 4 (C's first key is bc: C only needs to fill T0 K0 T1)
    #         K0 = min(10, 6) = 6
    #         T1: ends the transitionals of B (10..14: 4 frames) and C (0..10: 10 frames, of
    #             which T0 + K0 = 10 are spanned already) -> min(4, 0) = 0
    #         K1 = min(6, 20) = 6
    #         T2: ends A's (15..20: 5 frames, K1 + T1 = 6 spanned) -> 0, and C's (30..32: 2)
    #             -> min(0, 2) = 0
    #         K2 = min(5, 8) = 5
    #         T3: A 25..40: 15, B 20..30: 10 but T2 + K2 = 5 spanned -> 5, C 40..50: 10 -> 5
    assert [(s.kind, s.name, s.start, s.length, s.between) for s in tl.segments] == [
        ("transitional", "T0", 0, 4, None), ("key", "ab", 4, 6, ("A", "B")),
        ("transitional", "T1", 10, 0, None), ("key", "bc", 10, 6, ("B", "C")),
        ("transitional", "T2", 16, 0, None), ("key", "ac", 16, 5, ("A", "C")),
        ("transitional", "T3", 21, 5, None)]
    assert tl.n_frames == 26 and tl.actors == ("A", "B", "C")
    ab, bc, ac = tl.keys
    # key pieces: each normalises its two actors' ranges
    assert ab.frames["A"].tolist() == [5, 6, 8, 10, 11, 13] and ab.frames["B"].tolist() == [4, 5, 6, 7, 8, 9]
    assert bc.frames["B"].tolist() == [14, 15, 16, 17, 18, 19]
    assert bc.frames["C"].tolist() == [10, 13, 16, 20, 23, 26]
    assert ac.frames["C"].tolist() == [32, 33, 35, 36, 38]
    # C's first transitional (0..10) spans T0 + ab = 10 frames: every frame once
    assert tl.source["C"][0:10].tolist() == list(range(10))
    assert ab.frames["C"].tolist() == [4, 5, 6, 7, 8, 9] and ab.source["C"] == (4, 10)
    # A's transitional 15..20 (5 frames) spans bc's 6 frames: one frame shown twice
    assert bc.frames["A"].tolist() == [15, 15, 16, 17, 18, 19]
    # B's transitional after bc (20..30) spans ac (5) + T3 (5): every frame once
    assert tl.source["B"][16:26].tolist() == list(range(20, 30))
    # A's tail 25..40 into 5 frames
    assert tl.source["A"][21:26].tolist() == [25, 28, 31, 34, 37]
    spans = tl.spans("A")
    assert [(s.kind, s.key, s.before, s.after, s.source, s.start, s.stop) for s in spans] == [
        ("transitional", None, None, 0, (0, 5), 0, 4), ("key", 0, None, None, (5, 15), 4, 10),
        ("transitional", None, 0, 2, (15, 20), 10, 16), ("key", 2, None, None, (20, 25), 16, 21),
        ("transitional", None, 2, None, (25, 40), 21, 26)]
    for a in tl.actors:   # every actor's spans tile the timeline and its capture
        sp = tl.spans(a)
        assert sp[0].start == 0 and sp[-1].stop == tl.n_frames
        assert all(x.stop == y.start for x, y in zip(sp, sp[1:]))
        assert all(x.source[1] == y.source[0] for x, y in zip(sp, sp[1:]))
        assert sp[0].source[0] == 0 and sp[-1].source[1] == tl.capture_frames[a]
        for seg in tl.segments:   # each piece's source ranges tile the capture too
            f = seg.frames[a]
            assert len(f) == seg.length
            lo, hi = seg.source[a]
            assert np.all((f >= min(lo, hi - 1)) & (f < max(hi, lo + 1)))


def test_an_empty_transitional_holds_the_previous_key_frame():
    # C's keys touch (ac ends at 10, cb starts at 10) while A and B fill ab (8 frames) between
    tl = build_scene_timeline([(("A", "C"), (0, 6), (4, 10)), (("A", "B"), (6, 14), (0, 8)),
                               (("C", "B"), (10, 14), (8, 12))],
                              {"A": 14, "B": 12, "C": 14}, ["ac", "ab", "cb"])
    ab = tl.key("ab")
    assert ab.frames["C"].tolist() == [9] * 8   # C holds the last frame of ac
    assert tl.spans("C")[2].source == (10, 10)


def test_scene_timeline_errors():
    with pytest.raises(SegmentError, match=r"key\[0\] \(k\) must be between two different actors"):
        build_scene_timeline([(("A", "A"), (0, 2), (2, 4))], {"A": 5}, ["k"])
    with pytest.raises(SegmentError, match=r"key\[1\] \(m\)\.C = \[3, 5\] overlaps"):
        build_scene_timeline([(("A", "C"), (0, 2), (2, 4)), (("B", "C"), (0, 2), (3, 5))],
                             {"A": 5, "B": 5, "C": 5}, ["k", "m"])
    with pytest.raises(SegmentError, match=r"ends beyond the 5 frames of actor B"):
        build_scene_timeline([(("A", "B"), (0, 2), (2, 6))], {"A": 5, "B": 5})


def test_from_script_of_three_actors():
    from mhvcsp.inputs.script import parse_script

    script = parse_script({
        "actors": {"A": {"frames": "A"}, "B": {"frames": "B"}, "C": {"frames": "C"}},
        "key": [{"A": [1, 4], "B": [2, 8], "type": "end&end", "name": "k"},
                {"between": ["C", "B"], "C": [0, 3], "B": [9, 12], "type": "end&end",
                 "name": "m"}],
    }, base_dir="/tmp")
    with pytest.raises(SegmentError, match="counts for actor C"):
        Timeline.from_script(script, 6, 12)
    tl = Timeline.from_script(script, counts={"A": 6, "B": 12, "C": 5})
    assert tl.key("m").between == ("C", "B") and tl.key("m").frames["B"].tolist() == [9, 10, 11]
    assert tl.to_list()[0] == {"A": 0, "B": 0, "C": 0}
