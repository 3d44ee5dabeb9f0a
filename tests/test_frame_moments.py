"""The one-pass frame shapes (issue 20): `MeshSequence.read_moments` (decode, checks and moments
in one compiled call over the file, no face array) gives the root, volume, boxes and extents of
the slow path (`read_arrays`, `mesh_moments`, `ground_extents`) bit for bit, on PLY files of
every supported layout, units and up axis; open meshes, bad and degenerate files go the slow
way and give its answer or its error."""
from __future__ import annotations

import warnings
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mhvcsp.errors import MeshError
from mhvcsp.inputs.sequence import MeshSequence
from mhvcsp.volumes import frames as frames_module
from mhvcsp.volumes.frames import directions, frame_shapes

_DT = {"float": "<f4", "double": "<f8", "uchar": "u1", "char": "i1", "ushort": "<u2",
       "int": "<i4", "uint": "<u4"}


def _write(path, vertices, faces, *, real="float", count="uchar", index="int", colours=False):
    props = [(c, real) for c in "xyz"] + ([(c, "uchar") for c in ("red", "green", "blue")]
                                          if colours else [])
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(vertices)}"]
    head += [f"property {t} {n}" for n, t in props]
    head += [f"element face {len(faces)}", f"property list {count} {index} vertex_indices",
             "end_header"]
    v = np.zeros(len(vertices), np.dtype([(n, _DT[t]) for n, t in props]))
    for d, c in enumerate("xyz"):
        v[c] = vertices[:, d]
    if colours:
        for c in ("red", "green", "blue"):
            v[c] = 200
    f = np.zeros(len(faces), np.dtype([("n", _DT[count]), ("i", _DT[index], (3,))]))
    f["n"] = 3
    f["i"] = faces
    with open(path, "wb") as fh:
        fh.write(("\n".join(head) + "\n").encode())
        fh.write(v.tobytes())
        fh.write(f.tobytes())


def _actor(paths: dict, units: str, up: str):
    parts = {p: MeshSequence(files, name=p, units=units, up=up) for p, files in paths.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for seq in parts.values():
            seq.read_arrays(0)   # the scale check the edit's first load makes
    return SimpleNamespace(name="A", parts=parts, head=None)


def _slow(monkeypatch, actor, frames):
    with monkeypatch.context() as m:
        m.setattr(MeshSequence, "read_moments", lambda self, k, d: None)
        return frame_shapes(actor, frames, workers=1)


def _same(a, b):
    assert a.keys() == b.keys()
    for f in a:
        x, y = a[f], b[f]
        assert x.root.tobytes() == y.root.tobytes() and x.volume == y.volume
        assert x.boxes.keys() == y.boxes.keys()
        for p in x.boxes:
            assert x.boxes[p].tobytes() == y.boxes[p].tobytes()
            assert x.extents[p].tobytes() == y.extents[p].tobytes()


def _counting(monkeypatch):
    """A list that gets, per part frame, whether the one-pass path answered."""
    hits = []
    real = frames_module._fast_part

    def counted(seq, f, units):
        out = real(seq, f, units)
        hits.append(out is not None)
        return out

    monkeypatch.setattr(frames_module, "_fast_part", counted)
    return hits


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), real=st.sampled_from(["float", "double"]),
       count=st.sampled_from(["uchar", "char", "ushort", "int", "uint"]),
       index=st.sampled_from(["int", "uint"]), colours=st.booleans(),
       units=st.sampled_from(["m", "mm", "cm"]), up=st.sampled_from(["z", "y"]),
       hole=st.booleans())
def test_one_pass_shapes_equal_the_slow_path(tmp_path_factory, monkeypatch, seed, real, count,
                                             index, colours, units, up, hole):
    rng = np.random.default_rng(seed)
    tmp = tmp_path_factory.mktemp("frames")
    scale = {"m": 1.0, "mm": 1000.0, "cm": 100.0}[units]
    paths = {}
    for p, make in (("body", lambda: trimesh.creation.icosphere(subdivisions=2, radius=0.3)),
                    ("sword", lambda: trimesh.creation.box(extents=rng.uniform(0.02, 0.9, 3)))):
        paths[p] = []
        for f in range(3):
            m = make()
            m.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
            m.apply_translation(rng.uniform(-30, 30, 3))
            faces = m.faces[1:] if hole and p == "body" and f == 1 else m.faces  # an open frame
            path = tmp / f"{p}_{f}.ply"
            _write(path, m.vertices * scale, faces, real=real, count=count, index=index,
                   colours=colours)
            paths[p].append(path)
    actor = _actor(paths, units, up)
    hits = _counting(monkeypatch)
    fast = frame_shapes(actor, [0, 1, 2], workers=1)
    assert sum(hits) == 6 - (1 if hole else 0)   # the open frame's caps: the slow path
    monkeypatch.undo()
    _same(fast, _slow(monkeypatch, actor, [0, 1, 2]))


def test_bad_and_degenerate_files_go_the_slow_way(tmp_path, monkeypatch):
    box = trimesh.creation.box(extents=(0.4, 0.5, 1.7))
    ok, bad, flat = tmp_path / "ok.ply", tmp_path / "bad.ply", tmp_path / "flat.ply"
    _write(ok, box.vertices, box.faces)
    faces = box.faces.copy()
    faces[5, 1] = 99   # an index outside the vertices: trimesh's reader has the last word
    _write(bad, box.vertices, faces)
    _write(flat, np.zeros((3, 3)), np.array([[0, 1, 2]]))   # no area
    seq = MeshSequence([ok, bad, flat], name="body")
    seq.read_arrays(0)
    d = directions()
    assert seq.read_moments(0, d) is not None
    assert seq.read_moments(1, d) is None and seq.read_moments(2, d) is None
    actor = SimpleNamespace(name="A", parts={"body": seq}, head=None)
    with pytest.raises(MeshError, match="degenerate"):
        frame_shapes(actor, [2], workers=1)
    shape = frame_shapes(actor, [0], workers=1)[0]
    np.testing.assert_allclose(shape.root, 0.0, atol=1e-7)
    assert shape.volume == pytest.approx(0.4 * 0.5 * 1.7, rel=1e-6)   # float32 corners
    _same({0: shape}, _slow(monkeypatch, actor, [0]))


def test_in_memory_and_unchecked_sequences_take_the_slow_path(tmp_path):
    box = trimesh.creation.box(extents=(0.4, 0.5, 1.7))
    path = tmp_path / "f.ply"
    _write(path, box.vertices, box.faces)
    d = directions()
    assert MeshSequence([path]).read_moments(0, d) is None   # the scale warning not yet given
    assert MeshSequence.from_meshes([box]).read_moments(0, d) is None
