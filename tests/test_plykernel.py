"""The one compiled PLY body decoder (`mhvcsp.inputs.plykernel.decode_body`, behind
`decode_triangles` and `decode_moments`) against a NumPy reference of what each promises, bit
for bit, on random bodies of every layout the reader hands it (float or double coordinates with
other vertex properties after them, list counts of 1, 2 or 4 bytes signed or not, signed or
unsigned indices), with special coordinates (signed zeros, subnormals, huge, inf, nan) and
damaged faces (a count that is not 3, an index outside the vertices or negative)."""
from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mhvcsp.inputs import plykernel
from mhvcsp.volumes import frames

_COUNTS = {1: "u1", -1: "i1", 2: "<u2", -2: "<i2", 4: "<u4", -4: "<i4"}
_SPECIAL = {"float": [0.0, -0.0, 1e-45, -3e-42, 3.0e38, 1.5e-38],
            "double": [0.0, -0.0, 5e-324, -2.2e-310, 1.7e308, 2.3e-308]}


def _body(rng, nv, nf, real, extra, count, signed, damage):
    """``(buf, layout, vertices, raw faces)``: a PLY body (after a 7-byte stand-in header) and
    the `decode_triangles` layout arguments."""
    real_t = "<f4" if real == "float" else "<f8"
    v = rng.normal(0.0, 300.0, (nv, 3))
    if rng.random() < 0.5:   # special values in some coordinates
        picks = rng.integers(0, nv * 3, 4)
        v.flat[picks] = rng.choice(_SPECIAL[real], 4)
    if damage == "nan":
        v[rng.integers(nv), rng.integers(3)] = rng.choice([np.nan, np.inf, -np.inf])
    vt = np.dtype([("xyz", real_t, (3,))] + [(f"p{k}", "u1") for k in range(extra)])
    vert = np.zeros(nv, vt)
    vert["xyz"] = v
    for k in range(extra):
        vert[f"p{k}"] = rng.integers(0, 256, nv)
    faces = rng.integers(0, nv, (nf, 3)).astype(np.int64)
    counts = np.full(nf, 3, np.int64)
    at = rng.integers(nf) if nf else 0
    if damage == "count":   # low byte 3 where the count is wider, or another count
        counts[at] = rng.choice([c for c in (4, 2, 0, 3 + 256, 3 + 2**24, -253)
                                 if _fits(c, count)])
    elif damage == "index":
        faces[at, rng.integers(3)] = rng.choice([nv, nv + 7, -1, -2**31] if signed
                                                else [nv, nv + 7, 2**31, 2**32 - 1])
    ft = np.dtype([("n", _COUNTS[count]), ("i", "<i4" if signed else "<u4", (3,))])
    face = np.zeros(nf, ft)
    face["n"] = counts.astype(_COUNTS[count])
    face["i"] = faces.astype(ft["i"].base)
    head = b"header\n"
    buf = np.frombuffer(head + vert.tobytes() + face.tobytes(), np.uint8)
    layout = (len(head), nv, vt.itemsize, 4 if real == "float" else 8, nf, ft.itemsize, count,
              signed)
    return buf, layout, vert["xyz"].astype(np.float64), face


def _fits(c, count):
    info = np.iinfo(_COUNTS[count])
    return info.min <= c <= info.max


def _reference_triangles(vertices, face, nv):
    ok = (bool(np.isfinite(vertices).all()) and bool((face["n"].astype(np.int64) == 3).all())
          and bool(((face["i"].astype(np.int64) >= 0) & (face["i"].astype(np.int64) < nv)).all()))
    return ok, face["i"].astype(np.int64)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), nv=st.integers(1, 30), nf=st.integers(0, 30),
       real=st.sampled_from(["float", "double"]), extra=st.sampled_from([0, 0, 3, 4]),
       count=st.sampled_from(sorted(_COUNTS)), signed=st.booleans(),
       damage=st.sampled_from([None, None, "nan", "count", "index"]),
       up=st.sampled_from([("m", "z"), ("mm", "y"), ("cm", "z")]))
def test_decoders_agree_with_the_reference_bit_for_bit(seed, nv, nf, real, extra, count, signed,
                                                       damage, up):
    from mhvcsp.inputs.sequence import _transform3

    rng = np.random.default_rng(seed)
    if damage in ("count", "index") and nf == 0:
        nf = 1
    buf, layout, vertices, face = _body(rng, nv, nf, real, extra, count, signed, damage)
    ok, faces = _reference_triangles(vertices, face, nv)
    got_v, got_f, lo, hi, got_ok = plykernel.decode_triangles(buf, *layout)
    assert got_ok == ok
    if ok:
        assert got_v.tobytes() == vertices.tobytes() and got_f.tobytes() == faces.tobytes()
        assert lo.tobytes() == vertices.min(axis=0).tobytes()
        assert hi.tobytes() == vertices.max(axis=0).tobytes()
    m, identity = _transform3(*up)
    d = frames.directions()
    code, vol, mom, area, blo, bhi, ext = plykernel.decode_moments(buf, *layout, m, identity, d)
    if not ok:
        assert code == 1
        return
    extent = float((vertices.max(axis=0) - vertices.min(axis=0)).max())
    if extent == 0.0 or not plykernel.has_area(vertices, faces, 1e-12 * extent * extent):
        assert code == 2
        return
    assert code == 0
    v = vertices.copy()
    if not identity:
        plykernel.transform_in_place(v, m)
    want = frames._moments_kernel(v, faces)
    assert [np.float64(vol).tobytes(), mom.tobytes(), area.tobytes(), blo.tobytes(),
            bhi.tobytes()] == [np.float64(want[0]).tobytes()] + [w.tobytes() for w in want[1:]]
    assert ext.tobytes() == frames._extents_kernel(v, d).tobytes()


def test_the_area_check_finds_a_late_face_and_the_moments_sum_every_face():
    """Faces before the first one with area (above the tolerance) count in the moments as the
    rest: the decoder starts summing from the first face once it has found one with area."""
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 1e-13, 0]])
    faces = np.array([[0, 1, 4], [1, 1, 2], [0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    vt = np.dtype([("xyz", "<f4", (3,))])
    ft = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    vert = np.zeros(len(v), vt)
    vert["xyz"] = v
    face = np.zeros(len(faces), ft)
    face["n"], face["i"] = 3, faces
    buf = np.frombuffer(vert.tobytes() + face.tobytes(), np.uint8)
    layout = (0, len(v), 12, 4, len(faces), 13, 1, True)
    code, vol, mom, area, *_ = plykernel.decode_moments(buf, *layout, np.eye(3), True,
                                                        frames.directions())
    v = vert["xyz"].astype(np.float64)
    assert not plykernel.has_area(v, faces[:2], 1e-12)
    want = frames._moments_kernel(v, faces)
    without = frames._moments_kernel(v, faces[2:])
    assert code == 0 and vol == want[0] and want[1].tobytes() != without[1].tobytes()
    assert mom.tobytes() == want[1].tobytes() and area.tobytes() == want[2].tobytes()


def test_u32_is_the_little_endian_word_at_any_byte():
    """`plykernel._u32` (one unaligned load) reads the little-endian uint32 at every offset,
    the top bit included."""
    from numba import njit

    @njit
    def words(buf):
        out = np.empty(buf.shape[0] - 3, np.int64)
        for at in range(out.shape[0]):
            out[at] = plykernel._u32(buf, at)
        return out

    buf = np.random.default_rng(5).integers(0, 256, 203).astype(np.uint8)
    buf[:8] = 255
    want = [int(np.frombuffer(buf[at:at + 4].tobytes(), "<u4")[0]) for at in range(200)]
    assert words(buf).tolist() == want
    ro = buf.view()
    ro.flags.writeable = False   # the decoders' read-only type
    assert words(ro).tolist() == want
