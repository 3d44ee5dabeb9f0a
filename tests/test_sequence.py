"""Mesh sequences, head tracks and actors: formats, units and axes, laziness, errors."""
from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest
import trimesh

from mhvcsp.errors import HeadTrackError, InputNotFoundError, MeshError
from mhvcsp.inputs import sequence
from mhvcsp.inputs.actors import load_actor
from mhvcsp.inputs.sequence import (
    Actor, HeadTrack, InputWarning, MeshSequence, convert_points, frame_count, frame_files,
    frame_root,
    load_mesh, natural_key,
)

HEADER = "frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z\n"


def _box(extents, centre, colour=None):
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(centre)
    if colour is not None:
        mesh.visual.vertex_colors = np.tile(colour, (len(mesh.vertices), 1))
    return mesh


def _write_frames(folder, n, *, name="body", ext="ply", start=0, step=10.0, scale=1000.0):
    """n boxes 0.4 x 1.7 x 0.3 m (y up, in `scale` units per metre), moving along x."""
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(n):
        box = _box(np.array([0.4, 1.7, 0.3]) * scale,
                   (k * step, 0.85 * scale, 0.0), colour=[200, 120, 40, 255])
        box.export(folder / f"{name}_{start + k:04d}.{ext}")


# ---------------------------------------------------------------------------------------
# units, axes, formats
# ---------------------------------------------------------------------------------------


def test_y_up_is_a_proper_rotation():
    p = convert_points([[1.0, 2.0, 3.0]], units="mm", up="y")
    assert np.allclose(p, [[0.001, -0.003, 0.002]])
    m = sequence.input_transform(units="m", up="y")[:3, :3]
    assert np.isclose(np.linalg.det(m), 1.0)


@pytest.mark.parametrize("ext", ["ply", "obj", "stl", "off", "glb"])
@pytest.mark.parametrize("units, per_metre", [("mm", 1000.0), ("cm", 100.0), ("m", 1.0)])
def test_every_format_and_unit_gives_metres_z_up(tmp_path, ext, units, per_metre):
    # a box 0.4 (x) by 0.3 (depth) by 1.7 (up) m, centred at x = 0.1, depth -0.05, feet at 0
    box = _box(np.array([0.4, 1.7, 0.3]) * per_metre,
               np.array([0.1, 0.85, -0.05]) * per_metre)
    box.export(tmp_path / f"f.{ext}")
    mesh = load_mesh(tmp_path / f"f.{ext}", units=units, up="y")
    # (x, y, z) -> (x, -z, y): depth z in [-0.2, 0.1] becomes y in [-0.1, 0.2]
    assert np.allclose(mesh.bounds, [[-0.1, -0.1, 0.0], [0.3, 0.2, 1.7]], atol=1e-6)
    assert np.isclose(abs(mesh.volume), 0.4 * 0.3 * 1.7, rtol=1e-6)
    assert mesh.volume > 0  # winding kept: outward normals stay outward


def test_z_up_metres_is_unchanged(tmp_path):
    box = _box((1.0, 2.0, 3.0), (5.0, 6.0, 7.0))
    box.export(tmp_path / "b.ply")
    mesh = load_mesh(tmp_path / "b.ply")
    assert np.allclose(mesh.bounds, box.bounds)


def test_vertex_colours_are_kept(tmp_path):
    _box((1, 1, 1), (0, 0, 0), colour=[10, 20, 30, 255]).export(tmp_path / "c.ply")
    mesh = load_mesh(tmp_path / "c.ply")
    assert mesh.visual.kind == "vertex"
    assert np.all(mesh.visual.vertex_colors == [10, 20, 30, 255])


def test_scene_with_several_geometries_is_concatenated(tmp_path):
    scene = trimesh.Scene([_box((1, 1, 1), (0, 0, 0)), _box((1, 1, 1), (3, 0, 0))])
    scene.export(tmp_path / "s.glb")
    mesh = load_mesh(tmp_path / "s.glb")
    assert len(mesh.faces) == 24
    assert np.isclose(mesh.volume, 2.0)
    assert np.allclose(mesh.bounds, [[-0.5, -0.5, -0.5], [3.5, 0.5, 0.5]])


def test_textures_become_vertex_colours_and_uncoloured_parts_get_a_default(tmp_path):
    from PIL import Image

    textured = _box((1, 1, 1), (0, 0, 0))
    uv = np.full((len(textured.vertices), 2), 0.5)
    image = Image.new("RGB", (4, 4), (250, 10, 10))
    textured.visual = trimesh.visual.TextureVisuals(uv=uv, image=image)
    plain = _box((1, 1, 1), (3, 0, 0))
    trimesh.Scene([textured, plain]).export(tmp_path / "t.glb")
    mesh = load_mesh(tmp_path / "t.glb")
    assert mesh.visual.kind == "vertex"
    colours = mesh.visual.vertex_colors
    red = mesh.vertices[:, 0] < 1.5
    assert np.all(np.abs(colours[red, :3].astype(int) - [250, 10, 10]) <= 2)
    assert np.all(colours[~red] == sequence.DEFAULT_COLOUR)


def test_scale_warning_for_wrong_units(tmp_path):
    _write_frames(tmp_path / "A", 2)  # millimetres
    seq = MeshSequence.from_source(str(tmp_path / "A/body_{frame:04d}.ply"), units="m", up="y")
    with pytest.warns(InputWarning, match="units = 'mm'"):
        seq[0]
    good = MeshSequence.from_source(str(tmp_path / "A/body_{frame:04d}.ply"), units="mm", up="y")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        good[0]


# ---------------------------------------------------------------------------------------
# frame files: patterns, folders, gaps
# ---------------------------------------------------------------------------------------


def test_natural_key_orders_numbers():
    names = ["body_10.ply", "body_2.ply", "body_1.ply", "Body_3.ply"]
    assert sorted(names, key=natural_key) == ["body_1.ply", "body_2.ply", "Body_3.ply",
                                              "body_10.ply"]


def test_folder_in_natural_order(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for k in (1, 2, 10, 3):
        _box((1, 1, 1), (k, 0, 0)).export(folder / f"body_{k}.ply")
    (folder / "notes.txt").write_text("not a mesh")
    (folder / ".hidden.ply").write_text("ignored")
    seq = MeshSequence.from_source(folder)
    assert len(seq) == 4
    assert [p.name for p in map(seq.path, range(4))] == ["body_1.ply", "body_2.ply",
                                                         "body_3.ply", "body_10.ply"]
    assert [round(seq[k].centroid[0]) for k in range(4)] == [1, 2, 3, 10]


def test_pattern_and_folder_agree(tmp_path):
    _write_frames(tmp_path / "A", 5)
    by_pattern = MeshSequence.from_source(str(tmp_path / "A/body_{frame:04d}.ply"), units="mm")
    by_folder = MeshSequence.from_source(tmp_path / "A", units="mm")
    assert len(by_pattern) == len(by_folder) == 5
    for k in range(5):
        assert by_pattern.path(k) == by_folder.path(k)
        assert np.allclose(by_pattern[k].vertices, by_folder[k].vertices)


def test_pattern_starts_at_first_existing_frame(tmp_path):
    _write_frames(tmp_path / "A", 4, start=7)
    files = frame_files(str(tmp_path / "A/body_{frame:04d}.ply"))
    assert [f.name for f in files] == [f"body_{k:04d}.ply" for k in range(7, 11)]
    # an unpadded pattern does not match padded names
    with pytest.raises(InputNotFoundError, match="zero padding"):
        frame_files(str(tmp_path / "A/body_{frame}.ply"))


def test_unpadded_pattern_counts_past_nine(tmp_path):
    folder = tmp_path / "u"
    folder.mkdir()
    for k in range(12):
        _box((1, 1, 1), (k, 0, 0)).export(folder / f"f{k}.stl")
    files = frame_files(str(folder / "f{frame}.stl"))
    assert [f.name for f in files] == [f"f{k}.stl" for k in range(12)]


def test_gap_names_the_missing_frame(tmp_path):
    _write_frames(tmp_path / "A", 6)
    (tmp_path / "A/body_0003.ply").unlink()
    with pytest.raises(InputNotFoundError, match=r"frame 3 is missing: .*body_0003\.ply"):
        frame_files(str(tmp_path / "A/body_{frame:04d}.ply"), what="edit.toml: actors.A.frames")


@pytest.mark.parametrize("source, text", [
    ("nowhere/body_{frame:04d}.ply", "folder .* does not exist"),
    ("nowhere", "does not exist"),
    ("empty", "has no mesh files"),
])
def test_missing_sources(tmp_path, source, text):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputNotFoundError, match=text):
        frame_files(str(tmp_path / source))
    with pytest.raises(InputNotFoundError, match=text):
        frame_count(str(tmp_path / source))


def test_frame_count_is_the_number_of_frame_files(tmp_path):
    _write_frames(tmp_path / "A", 4, start=7)
    for source in (str(tmp_path / "A/body_{frame:04d}.ply"), tmp_path / "A"):
        assert frame_count(source) == len(frame_files(source)) == 4
    (tmp_path / "A/body_0009.ply").unlink()
    with pytest.raises(InputNotFoundError, match=r"frame 2 is missing: .*body_0009\.ply"):
        frame_count(str(tmp_path / "A/body_{frame:04d}.ply"))


# ---------------------------------------------------------------------------------------
# bad frames
# ---------------------------------------------------------------------------------------


def _ascii_ply(vertices, faces):
    lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}",
             "property float x", "property float y", "property float z",
             f"element face {len(faces)}", "property list uchar int vertex_indices",
             "end_header"]
    lines += [" ".join(str(c) for c in v) for v in vertices]
    lines += ["3 " + " ".join(str(i) for i in f) for f in faces]
    return "\n".join(lines) + "\n"


def test_bad_frames_raise_mesh_error_naming_file_and_frame(tmp_path):
    box = _box((1, 1, 1), (0, 0, 0))
    box.export(tmp_path / "f_0000.ply")
    data = (tmp_path / "f_0000.ply").read_bytes()
    (tmp_path / "f_0001.ply").write_bytes(data[: len(data) // 2])            # truncated
    (tmp_path / "f_0002.ply").write_text("hello, I am not a mesh\n")          # garbage
    (tmp_path / "f_0003.ply").write_text(_ascii_ply(                          # NaN
        [(0, 0, 0), (1, 0, 0), ("nan", 1, 0)], [(0, 1, 2)]))
    (tmp_path / "f_0004.ply").write_text(_ascii_ply(                          # degenerate
        [(0, 0, 0), (1, 0, 0), (2, 0, 0)], [(0, 1, 2), (0, 0, 1)]))
    trimesh.PointCloud(np.random.default_rng(0).random((10, 3))).export(tmp_path / "f_0005.ply")
    (tmp_path / "f_0006.ply").write_bytes(b"")                                # empty
    seq = MeshSequence.from_source(str(tmp_path / "f_{frame:04d}.ply"))
    assert len(seq) == 7
    seq[0]
    expectations = {1: "cannot be read", 2: "cannot be read", 3: "NaN", 4: "degenerate",
                    5: "not a triangle mesh", 6: "cannot be read|no triangles|not a triangle"}
    for k, text in expectations.items():
        with pytest.raises(MeshError, match=text) as info:
            seq[k]
        assert f"f_{k:04d}.ply (frame {k})" in str(info.value)


# ---------------------------------------------------------------------------------------
# laziness and the cache
# ---------------------------------------------------------------------------------------


def test_frames_load_on_demand_and_cache_is_bounded(tmp_path, monkeypatch):
    _write_frames(tmp_path / "A", 10)
    calls = []
    real = sequence._load_frame

    def counting(path, **kw):
        calls.append(path.name)
        return real(path, **kw)

    monkeypatch.setattr(sequence, "_load_frame", counting)
    seq = MeshSequence.from_source(str(tmp_path / "A/body_{frame:04d}.ply"), units="mm",
                                   cache_size=3)
    assert calls == [] and len(seq) == 10           # listing opens nothing
    seq[4]
    seq[4]
    assert calls == ["body_0004.ply"]               # the second access is a cache hit
    for k in range(10):
        seq[k]
    assert len(seq.cached) == 3 and seq.cached == (7, 8, 9)
    seq[0]                                          # evicted: loaded again
    assert calls.count("body_0000.ply") == 2
    assert seq.loads == len(calls)


def test_getitem_returns_a_copy(tmp_path):
    _write_frames(tmp_path / "A", 2)
    seq = MeshSequence.from_source(tmp_path / "A", units="mm")
    first = seq[0]
    first.apply_translation((100, 0, 0))
    assert np.allclose(seq[0].bounds[:, 0], [-0.2, 0.2])


def test_negative_index_and_out_of_range(tmp_path):
    _write_frames(tmp_path / "A", 3)
    seq = MeshSequence.from_source(tmp_path / "A", units="mm")
    assert seq.path(-1).name == "body_0002.ply"
    with pytest.raises(IndexError, match="outside"):
        seq[3]
    assert len(list(seq)) == 3


def test_pickle_drops_the_cache(tmp_path):
    _write_frames(tmp_path / "A", 3)
    seq = MeshSequence.from_source(tmp_path / "A", units="mm")
    seq[0]
    clone = pickle.loads(pickle.dumps(seq))
    assert clone.cached == () and len(clone) == 3
    assert np.allclose(clone[1].vertices, seq[1].vertices)


def test_from_meshes():
    meshes = [_box((1, 1, 1), (k, 0, 0)) for k in range(3)]
    seq = MeshSequence.from_meshes(meshes, name="m")
    assert len(seq) == 3 and seq.path(0) is None
    assert np.allclose(seq[2].centroid, (2, 0, 0))
    bad = trimesh.Trimesh(vertices=np.zeros((3, 3)), faces=[[0, 1, 2]], process=False)
    with pytest.raises(MeshError, match="mesh 1 of sequence m"):
        MeshSequence.from_meshes([meshes[0], bad], name="m")


# ---------------------------------------------------------------------------------------
# head tracks
# ---------------------------------------------------------------------------------------


def test_head_track_csv_converts_units_and_axes(tmp_path):
    rows = "".join(f"{k},{k * 10},1600,-200,0,0,-2\n" for k in (2, 0, 1))  # any row order
    (tmp_path / "h.csv").write_text(HEADER + rows)
    head = HeadTrack.from_csv(tmp_path / "h.csv", units="mm", up="y", n_frames=3)
    assert np.allclose(head.eye, [[0.0, 0.2, 1.6], [0.01, 0.2, 1.6], [0.02, 0.2, 1.6]])
    assert np.allclose(head.gaze, [[0, 1, 0]] * 3)  # -z (y up) is +y (z up), normalised


def test_head_track_columns_in_any_order(tmp_path):
    (tmp_path / "h.csv").write_text("gaze_x,gaze_y,gaze_z,frame,eye_x,eye_y,eye_z\n"
                                    "1,0,0,0,1,2,3\n")
    head = HeadTrack.from_csv(tmp_path / "h.csv")
    assert np.allclose(head.eye, [[1, 2, 3]]) and np.allclose(head.gaze, [[1, 0, 0]])


@pytest.mark.parametrize("text, n, match", [
    (HEADER + "0,0,0,1.6,1,0,0\n2,0,0,1.6,1,0,0\n", None, "no row for frame 1"),
    (HEADER + "0,0,0,1.6,1,0,0\n1,0,0,1.6,0,0,0\n", None, "frame 1 has a zero-length gaze"),
    (HEADER.replace("gaze_z", "gaze_zz") + "0,0,0,1.6,1,0,0\n", None,
     "unknown column 'gaze_zz' \\(did you mean 'gaze_z'\\?\\)"),
    ("frame,eye_x,eye_y,eye_z,gaze_x,gaze_y\n0,0,0,1.6,1,0\n", None, "lacks the column"),
    (HEADER + "0,0,0,1.6,1,0,0\n0,0,0,1.6,1,0,0\n", None, "frame 0 twice"),
    (HEADER + "0,0,0,1.6,1,0,0\n1,0,0,x,1,0,0\n", None, "line 3 \\(frame 1\\)"),
    (HEADER + "0,0,0,1.6,1,0,0\n", 2, "no row for frame 1"),
    (HEADER + "0,0,0,1.6,1,0,0\n1,0,0,1.6,1,0,0\n", 1, "outside"),
    (HEADER + "0,0,0,1.6,1,0\n", None, "line 2 has 6 values"),
    (HEADER, None, "no rows"),
    ("", None, "empty"),
])
def test_bad_head_tracks(tmp_path, text, n, match):
    (tmp_path / "h.csv").write_text(text)
    with pytest.raises(HeadTrackError, match=match) as info:
        HeadTrack.from_csv(tmp_path / "h.csv", n_frames=n)
    assert "h.csv" in str(info.value)


def test_constant_head_track():
    roots = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 0.1]])
    head = HeadTrack.constant(2, [0, 0, 3], 1500.0, roots, units="mm", up="y")
    assert np.allclose(head.eye, [[0, 0, 1.5], [1, 2, 1.6]])
    assert np.allclose(head.gaze, [[0, -1, 0]] * 2)


def test_frame_root_of_a_box_is_its_centre_at_the_feet():
    mesh = trimesh.util.concatenate([
        _box((0.4, 0.4, 1.7), (1.0, 2.0, 0.85)),
    ])
    # densify one side: the area-weighted centroid must not move
    dense = mesh.subdivide_to_size(0.05)
    assert np.allclose(frame_root(mesh), [1.0, 2.0, 0.0])
    assert np.allclose(frame_root(dense), [1.0, 2.0, 0.0])


# ---------------------------------------------------------------------------------------
# actors
# ---------------------------------------------------------------------------------------


def _actor_files(tmp_path, n=4):
    _write_frames(tmp_path / "A", n)
    _write_frames(tmp_path / "A", n, name="sword")
    return (MeshSequence.from_source(str(tmp_path / "A/body_{frame:04d}.ply"), units="mm",
                                     up="y"),
            MeshSequence.from_source(str(tmp_path / "A/sword_{frame:04d}.ply"), units="mm",
                                     up="y"))


def test_actor_parts_union_and_fallback_head(tmp_path):
    body, sword = _actor_files(tmp_path)
    actor = Actor("A", {"sword": sword, "body": body}, fallback_gaze=(0, 1, 0),
                  eye_height=1.5)
    assert list(actor.parts) == ["body", "sword"]
    assert actor.n_frames == 4 and len(actor) == 4
    assert len(actor.mesh(1).faces) == 24
    assert len(actor.mesh(1, parts=["sword"]).faces) == 12
    loads = body.loads
    assert np.allclose(actor.facing(2), [0, 1])
    assert body.loads == loads                      # facing needs no mesh
    eye = actor.head.eye
    assert np.allclose(eye[:, 0], [0.0, 0.01, 0.02, 0.03])
    assert np.allclose(eye[:, 2], 1.5)              # above the feet at z = 0
    assert np.allclose(actor.head.gaze, [[0, 1, 0]] * 4)
    with pytest.raises(KeyError, match="did you mean 'sword'"):
        actor.mesh(0, parts="swrod")


def test_actor_with_head_track_facing(tmp_path):
    body, _ = _actor_files(tmp_path, n=3)
    gaze = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -2.0, 0.5]])  # frame 1 vertical
    head = HeadTrack(eye=np.zeros((3, 3)), gaze=gaze)
    actor = Actor("B", {"body": body}, head)
    assert np.allclose(actor.facing(0), [2 ** -0.5, 2 ** -0.5])
    assert np.allclose(actor.facing(2), [0, -1])
    assert np.allclose(np.linalg.norm(actor.facings, axis=1), 1.0)
    assert actor.head is head


def test_actor_checks_counts(tmp_path):
    body, _ = _actor_files(tmp_path, n=3)
    short = MeshSequence.from_meshes([_box((1, 1, 1), (0, 0, 0))])
    with pytest.raises(MeshError, match="'sword' has 1 frames but 'body' has 3"):
        Actor("A", {"body": body, "sword": short})
    head = HeadTrack(eye=np.zeros((2, 3)), gaze=np.tile([1.0, 0, 0], (2, 1)))
    with pytest.raises(HeadTrackError, match="2 frames but the meshes have 3"):
        Actor("A", {"body": body}, head)


def test_load_actor_from_script(tmp_path):
    from mhvcsp.inputs.script import load_script

    _write_frames(tmp_path / "A", 5)
    _write_frames(tmp_path / "A", 5, name="sword")
    _write_frames(tmp_path / "B", 5)
    (tmp_path / "B/head.csv").write_text(
        HEADER + "".join(f"{k},0,1600,0,0,0,1\n" for k in range(5)))
    (tmp_path / "edit.toml").write_text("""
units = "mm"
up = "y"
[actors.A]
frames = "A/body_{frame:04d}.ply"
parts = { sword = "A/sword_{frame:04d}.ply" }
gaze = [0, 0, -1]
eye_height = 1500
[actors.B]
frames = "B"
head = "B/head.csv"
[[key]]
A = [1, 3]
B = [2, 5]
type = "end&end"
""")
    script = load_script(tmp_path / "edit.toml")
    a, b = load_actor(script, "A"), load_actor(script, "B")
    assert a.parts["body"].loads == 0 and list(a.parts) == ["body", "sword"]
    assert np.allclose(a.facing(0), [0, 1])           # input -z with y up is +y
    assert np.allclose(b.facing(4), [0, -1])
    assert np.allclose(b.head.eye[0], [0, 0, 1.6])
    assert np.allclose(a.head.eye[3], [0.03, 0.0, 1.5])
    assert a.parts["body"].loads == 5                 # the fallback eye opened every frame
    assert a.check_frames() == 10
    assert a.parts["body"].loads == 5                 # check_frames bypasses the cache


# ---------------------------------------------------------------------------------------
# the fast binary PLY reader gives what trimesh's reader gives
# ---------------------------------------------------------------------------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from mhvcsp.inputs.ply import read_triangle_ply  # noqa: E402

_PLY_TYPES = {"float": "f4", "double": "f8", "uchar": "u1", "uint8": "u1", "int": "i4",
              "uint": "u4", "ushort": "u2", "short": "i2", "float32": "f4", "char": "i1",
              "uint32": "u4"}


def _write_ply(path, vertices, faces, colours, *, fmt, real, count, index, alpha, normals,
               comment):
    """A PLY file of any of the layouts below; faces may have 3 or 4 corners each."""
    end = ">" if fmt == "binary_big_endian" else "<"
    props = [(c, real) for c in "xyz"]
    props += [(c, "float") for c in ("nx", "ny", "nz")] if normals else []
    cols = ["red", "green", "blue"] + (["alpha"] if alpha else []) if colours is not None else []
    props += [(c, "uchar") for c in cols]
    head = ["ply", f"format {fmt} 1.0"] + ([f"comment {comment}"] if comment else [])
    head += [f"element vertex {len(vertices)}"] + [f"property {t} {n}" for n, t in props]
    head += [f"element face {len(faces)}", f"property list {count} {index} vertex_indices",
             "end_header"]
    values = {c: vertices[:, d] for d, c in enumerate("xyz")}
    values.update({c: np.full(len(vertices), 0.5) for c in ("nx", "ny", "nz")})
    values.update({c: colours[:, d] for d, c in enumerate(cols)})
    with open(path, "wb") as fh:
        fh.write(("\n".join(head) + "\n").encode())
        if fmt == "ascii":
            for r in range(len(vertices)):
                fh.write((" ".join(repr(float(values[n][r])) if t in ("float", "double")
                                   else str(int(values[n][r])) for n, t in props) + "\n").encode())
            for f in faces:
                fh.write((f"{len(f)} " + " ".join(str(int(i)) for i in f) + "\n").encode())
            return
        vt = np.dtype([(n, end + _PLY_TYPES[t]) for n, t in props])
        v = np.zeros(len(vertices), vt)
        for n, _ in props:
            v[n] = values[n]
        fh.write(v.tobytes())
        for f in faces:
            fh.write(np.array([len(f)], end + _PLY_TYPES[count]).tobytes())
            fh.write(np.asarray(f, end + _PLY_TYPES[index]).tobytes())


def _reference(path):
    """What the loader gave before the fast path: trimesh's reader, flattened and copied."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mesh = sequence._flatten(trimesh.load(str(path), process=False))
    return sequence._Frame.of(mesh)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(3, 40), f=st.integers(1, 40),
       fmt=st.sampled_from(["binary_little_endian", "binary_little_endian",
                            "binary_big_endian", "ascii"]),
       real=st.sampled_from(["float", "double", "float32"]),
       count=st.sampled_from(["uchar", "int", "uint8", "ushort", "char", "short", "uint32"]),
       index=st.sampled_from(["int", "uint"]), colour=st.sampled_from([None, "rgb", "rgba"]),
       quads=st.sampled_from([0, 0, 1, 2]), normals=st.booleans(),
       comment=st.sampled_from(["", "made by a scanner", "TextureFile t.png"]))
def test_fast_ply_reader_gives_trimesh_arrays(tmp_path, seed, n, f, fmt, real, count, index,
                                              colour, quads, normals, comment):
    rng = np.random.default_rng(seed)
    vertices = rng.normal(0.0, 100.0, (n, 3)).astype(np.float32)
    faces = [list(rng.choice(n, 3, replace=False)) for _ in range(f)]
    if quads == 1 and n >= 4:  # every face a quad
        faces = [list(rng.choice(n, 4, replace=False)) for _ in range(f)]
    elif quads == 2 and n >= 4:  # one quad among triangles
        faces[-1] = list(rng.choice(n, 4, replace=False))
    colours = rng.integers(0, 256, (n, 4 if colour == "rgba" else 3)).astype(np.uint8) \
        if colour else None
    path = tmp_path / "frame.ply"
    _write_ply(path, vertices, faces, colours, fmt=fmt, real=real, count=count, index=index,
               alpha=colour == "rgba", normals=normals, comment=comment)
    supported = (fmt == "binary_little_endian" and not normals and "Texture" not in comment
                 and all(len(x) == 3 for x in faces))
    fast = read_triangle_ply(path)
    assert (fast is not None) == supported
    if not supported:
        return
    ours = sequence._read(path)
    ref = _reference(path)
    assert isinstance(ours, sequence._Frame)
    assert ours.vertices.dtype == ref.vertices.dtype and ours.faces.dtype == ref.faces.dtype
    assert np.array_equal(ours.vertices, ref.vertices) and np.array_equal(ours.faces, ref.faces)
    assert (ours.colours is None) == (ref.colours is None) and ref.face_colours is None
    if ref.colours is not None:
        assert ours.rgba().dtype == ref.colours.dtype
        assert np.array_equal(ours.rgba(), ref.colours)
        mesh = ours.mesh()
        assert mesh.visual.kind == "vertex"
        assert np.array_equal(mesh.visual.vertex_colors, ref.colours)


@pytest.mark.parametrize("damage", ["truncate", "extra-byte", "nan", "index", "count"])
def test_fast_ply_reader_leaves_damaged_files_to_trimesh(tmp_path, damage):
    rng = np.random.default_rng(1)
    vertices = rng.normal(0.0, 1.0, (8, 3)).astype(np.float32)
    faces = [[0, 1, 2], [2, 3, 4], [5, 6, 7]]
    if damage == "nan":
        vertices[3] = np.nan
    if damage == "index":
        faces[1] = [2, 3, 9]
    path = tmp_path / "frame.ply"
    _write_ply(path, vertices, faces, None, fmt="binary_little_endian", real="float",
               count="uchar", index="int", alpha=False, normals=False, comment="")
    assert read_triangle_ply(path) is not None or damage in ("nan", "index")
    data = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(data[:-5])
    elif damage == "extra-byte":
        path.write_bytes(data + b"\0")
    elif damage == "count":  # a face count of 4 in a file sized for triangles
        path.write_bytes(data[:-13] + b"\x04" + data[-12:])
    assert read_triangle_ply(path) is None


def test_synthetic_capture_frames_take_the_fast_path(tmp_path):
    from mhvcsp.synth import write_ply

    rng = np.random.default_rng(2)
    mesh = trimesh.creation.icosphere(subdivisions=3)
    colours = rng.integers(0, 256, (len(mesh.vertices), 3)).astype(np.uint8)
    write_ply(tmp_path / "f.ply", mesh.vertices * 1000.0, mesh.faces, colours)
    assert read_triangle_ply(tmp_path / "f.ply") is not None
    ours = sequence._read(tmp_path / "f.ply")
    ref = _reference(tmp_path / "f.ply")
    assert np.array_equal(ours.vertices, ref.vertices) and np.array_equal(ours.faces, ref.faces)
    assert np.array_equal(ours.rgba(), ref.colours)
    loaded = load_mesh(tmp_path / "f.ply", units="mm", up="y")
    assert loaded.visual.kind == "vertex" and np.array_equal(loaded.visual.vertex_colors[:, :3],
                                                             colours)


def test_hold_frames_keeps_every_frame_a_process_reads_again(tmp_path):
    """`plan_edit(hold_frames=True)` (mhvcsp demo: renders, figures and viewer after the edit)
    reads each frame file once however often it is asked for; by default only the last 16."""
    from scenes import write_reach_scene

    from mhvcsp.plan import plan_edit

    script = write_reach_scene(tmp_path, n_frames=30)
    for hold, loads in ((True, 30), (False, 60)):
        seq = plan_edit(script, hold_frames=hold).actors["B"].parts["body"]
        for _ in range(2):
            for k in range(len(seq)):
                seq[k]
        assert len(seq) == 30 and seq.loads == loads


@pytest.mark.parametrize("units,up", [("mm", "y"), ("cm", "z"), ("m", "y"), ("m", "z")])
def test_fast_load_converts_and_checks_area_as_numpy_does(tmp_path, units, up):
    """The binary PLY path converts units and axes and checks for area in compiled code:
    the vertices are those of the matrix product bit for bit (signed zeros included), a frame
    whose only face with area comes after the first chunks loads, one without fails."""
    rng = np.random.default_rng(3)
    v = rng.normal(0.0, 300.0, (5000, 3)).astype(np.float32)
    v[:7] = [0.0, -0.0, 0.0]
    v[7:9] = -0.0
    flat = np.c_[np.arange(9000) % 4000, np.arange(9000) % 4000, (np.arange(9000) + 1) % 4000]
    faces = np.r_[flat, [[4000, 4001, 4002]]]          # area only in the last face
    path = tmp_path / "f.ply"
    _write_ply(path, v, faces, None, fmt="binary_little_endian", real="float", count="uchar",
               index="int", alpha=False, normals=False, comment="")
    frame = sequence._load_frame(path, units=units, up=up)
    raw = v.astype(np.float64)
    expected = raw @ sequence.input_transform(units=units, up=up)[:3, :3].T
    if units == "m" and up == "z":
        expected = raw
    assert frame.vertices.tobytes() == np.ascontiguousarray(expected).tobytes()
    assert not frame.vertices.flags.writeable
    assert sequence._has_area(raw, faces[-1:], 600.0)
    _write_ply(path, v, flat, None, fmt="binary_little_endian", real="float", count="uchar",
               index="int", alpha=False, normals=False, comment="")
    with pytest.raises(MeshError, match="degenerate"):
        sequence._load_frame(path, units=units, up=up)
