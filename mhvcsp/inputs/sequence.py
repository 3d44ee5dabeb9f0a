"""Captured inputs: lazy, cached mesh sequences, head tracks and actors (METHOD.md section 0).

Everything here converts once, at load time, from the script's input units and up axis to the
toolkit's internal frame: metres, right-handed, z up (``up = "y"`` maps ``(x, y, z)`` to
``(x, -z, y)``, a proper rotation, so triangle winding is kept).

Frame ``k`` of a sequence is the ``k``-th frame file counted from 0: for a pattern such as
``"A/body_{frame:04d}.ply"`` the frame numbers must be consecutive from the first file that
exists (``body_0001.ply`` is then frame 0); for a folder the files are taken in natural order
(``body_2`` before ``body_10``). Meshes are opened only when a frame is asked for and kept in
a small LRU cache, so a sequence of any length costs only a directory listing up front.

Meshes are loaded with ``process=False``: vertices are not merged (an STL file stays a triangle
soup) and faces are not reordered; vertex colours are kept (textures become vertex colours).
"""
from __future__ import annotations

import collections
import csv
import functools
import math
import os
import re
import string
import threading
import warnings
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Sequence

import numpy as np

from ..errors import HeadTrackError, InputNotFoundError, MeshError, suggest
from .ply import read_triangle_bytes, read_triangle_frame

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

__all__ = [
    "MeshSequence", "HeadTrack", "Actor", "InputWarning", "MESH_EXTENSIONS", "HEAD_COLUMNS",
    "UNIT_SCALE", "Y_UP", "load_mesh", "validate_mesh", "frame_files", "frame_count", "natural_key",
    "input_transform", "convert_points", "convert_directions", "frame_root",
]

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
MESH_EXTENSIONS = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")
HEAD_COLUMNS = ("frame", "eye_x", "eye_y", "eye_z", "gaze_x", "gaze_y", "gaze_z")
PLAUSIBLE_SIZE_M = (0.05, 50.0)

#: (3, 3) float: the rotation from y-up input axes to z up, ``(x, y, z) -> (x, -z, y)``.
Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
Y_UP.setflags(write=False)


class InputWarning(UserWarning):
    """An input is usable but looks wrong (e.g. a mesh ~1000x too big for the declared units)."""


# ---------------------------------------------------------------------------------------
# units and axes
# ---------------------------------------------------------------------------------------


def _check_units(units: str, up: str) -> None:
    if units not in UNIT_SCALE:
        raise ValueError(f"units must be one of {sorted(UNIT_SCALE)}, got {units!r}"
                         f"{suggest(units, UNIT_SCALE)}")
    if up not in ("z", "y"):
        raise ValueError(f"up must be 'z' or 'y', got {up!r}")


def input_transform(*, units: str = "m", up: str = "z") -> np.ndarray:
    """(4, 4) float: the map from input coordinates to metres, z up."""
    _check_units(units, up)
    out = np.eye(4)
    out[:3, :3] = (Y_UP if up == "y" else np.eye(3)) * UNIT_SCALE[units]
    return out


@functools.cache
def _transform3(units: str, up: str) -> tuple[np.ndarray, bool]:
    """``(input_transform's (3, 3) block, whether the transform is the identity)``, made once
    per units and axes (the block is shared: not to be written)."""
    transform = input_transform(units=units, up=up)
    return (np.ascontiguousarray(transform[:3, :3]),
            bool(np.array_equal(transform, np.eye(4))))


def convert_points(points, *, units: str = "m", up: str = "z") -> np.ndarray:
    """(n, 3) float, metres z up, from input points `points` (n, 3) in `units`, `up` axis."""
    m = input_transform(units=units, up=up)[:3, :3]
    return np.asarray(points, dtype=float).reshape(-1, 3) @ m.T


def convert_directions(vectors, *, up: str = "z") -> np.ndarray:
    """(n, 3) float: input directions rotated to z up (not scaled, not normalised)."""
    m = input_transform(units="m", up=up)[:3, :3]
    return np.asarray(vectors, dtype=float).reshape(-1, 3) @ m.T


# ---------------------------------------------------------------------------------------
# frame files
# ---------------------------------------------------------------------------------------


def natural_key(name: str) -> tuple:
    """Sort key putting ``body_2`` before ``body_10`` (digit runs compare as numbers, case
    ignored; the exact name breaks ties)."""
    parts = re.split(r"(\d+)", name)
    return tuple((0, int(p)) if p.isdigit() else (1, p.lower()) for p in parts if p), name


def _is_pattern(source: str) -> bool:
    return "{" in source or "}" in source


def frame_files(source: str | os.PathLike, *, what: str = "") -> list[Path]:
    """The frame files of one part, frame 0 first.

    `source` is a frame pattern with a ``{frame}`` field in the file name (numbers consecutive
    from the first file that exists; a gap is an error naming the missing frame) or a folder
    whose mesh files (`MESH_EXTENSIONS`) are taken in natural order. `what` prefixes messages
    (e.g. ``"edit.toml: actors.A.frames"``). Nothing is opened.
    """
    found = _listed_frames(source, what)
    if isinstance(found, list):
        return found
    folder, name_pattern, first, last = found
    return [folder / name_pattern.format(frame=n) for n in range(first, last + 1)]


def frame_count(source: str | os.PathLike, *, what: str = "") -> int:
    """``len(frame_files(source, what=what))``, with the same errors, without making a path
    per frame (the script's check counts every part's frames before they are loaded)."""
    found = _listed_frames(source, what)
    return len(found) if isinstance(found, list) else found[3] - found[2] + 1


def _listed_frames(source: str | os.PathLike, what: str):
    """`frame_files` of a folder (a list), or of a pattern ``(folder, file name pattern,
    first number, last number)``: the files checked, their paths not made."""
    source = os.fspath(source)
    label = f"{what} " if what else ""
    if not _is_pattern(source):
        folder = Path(source)
        if not folder.is_dir():
            hint = ("it is a file; give a frame pattern such as body_{frame:04d}.ply or the "
                    "folder of frames") if folder.is_file() else "check the path"
            raise InputNotFoundError(f"{label}folder {folder} does not exist; {hint}")
        files = [p for p in folder.iterdir()
                 if p.suffix.lower() in MESH_EXTENSIONS and not p.name.startswith(".")
                 and p.is_file()]
        if not files:
            raise InputNotFoundError(
                f"{label}folder {folder} has no mesh files ({', '.join(MESH_EXTENSIONS)}); "
                f"put one file per frame there"
            )
        return sorted(files, key=lambda p: natural_key(p.name))

    folder = Path(os.path.dirname(source.format(frame=0)) or ".")
    name_pattern = os.path.basename(source)
    regex = "".join(
        re.escape(literal) + (r"(\d+)" if field is not None else "")
        for literal, field, _, _ in string.Formatter().parse(name_pattern)
    )
    if not folder.is_dir():
        raise InputNotFoundError(
            f"{label}frame pattern {source}: folder {folder} does not exist; check the path"
        )
    numbers = []
    compiled = re.compile(f"^{regex}$")
    for entry in os.scandir(folder):
        match = compiled.match(entry.name)
        if match and entry.is_file():
            n = int(match.group(1))
            if name_pattern.format(frame=n) == entry.name:
                numbers.append(n)
    if not numbers:
        raise InputNotFoundError(
            f"{label}no file matches the frame pattern {source} (e.g. "
            f"{folder / name_pattern.format(frame=0)}); check the pattern and its zero padding"
        )
    numbers.sort()
    first, last = numbers[0], numbers[-1]
    if len(numbers) != last - first + 1:
        present = set(numbers)
        missing = next(n for n in range(first, last + 1) if n not in present)
        gap = folder / name_pattern.format(frame=missing)
        raise InputNotFoundError(
            f"{label}frame {missing - first} is missing: {gap} "
            f"does not exist although frames {first}..{last} of {source} do; frame numbers must "
            f"be consecutive, fill the gap or renumber the files"
        )
    return folder, name_pattern, first, last


# ---------------------------------------------------------------------------------------
# one mesh
# ---------------------------------------------------------------------------------------


def _frame_label(path, frame) -> str:
    return f"{path}" + (f" (frame {frame})" if frame is not None else "")


def _has_area(vertices: np.ndarray, faces: np.ndarray, extent: float) -> bool:
    tri = vertices[faces]
    doubled = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return bool((doubled > 1e-12 * extent * extent).any())


def _extent(vertices: np.ndarray) -> float:
    """The largest side of the bounding box, ``np.ptp(vertices, axis=0).max()`` (per column:
    numpy reduces (n, 3) along axis 0 several times slower)."""
    return max(float(np.ptp(vertices[:, d])) for d in range(3))


def _validate_arrays(vertices: np.ndarray, faces: np.ndarray, label: str, *,
                     extent: float | None = None, area=None) -> None:
    """Raise `MeshError` for an empty, non-finite, badly indexed or degenerate frame; an
    `extent` (`_extent` of the vertices) says the vertices are known finite and the faces
    known to index them. `area` (`mhvcsp.inputs.plykernel.has_area`, float64 vertices and
    int64 faces) replaces the chunked numpy check by a compiled one, with the same answer."""
    if len(faces) == 0 or len(vertices) == 0:
        raise MeshError(f"{label} has no triangles; the frame file is empty or only holds "
                        f"points, re-export it with faces")
    if extent is not None:
        pass
    elif not np.isfinite(vertices).all():
        bad = ~np.isfinite(vertices).all(axis=1)
        raise MeshError(f"{label} has {int(bad.sum())} vertices with NaN or infinite "
                        f"coordinates (first: vertex {int(np.argmax(bad))}); repair or "
                        f"re-export the frame")
    elif faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(f"{label} has faces indexing missing vertices (the file is probably "
                        f"truncated or corrupt); re-export the frame")
    extent = _extent(vertices) if extent is None else extent
    # a few faces first: a real frame has area there, and the cross products are the cost
    chunks = [(0, 64)] + [(i, i + 4096) for i in range(64, len(faces), 4096)]
    if extent == 0.0 or not (
            area(vertices, faces, 1e-12 * extent * extent) if area is not None
            else any(_has_area(vertices, faces[a:b], extent) for a, b in chunks)):
        raise MeshError(f"{label} has only degenerate (zero-area) triangles; the frame holds no "
                        f"surface, re-export it")


def validate_mesh(mesh, label: str) -> None:
    """Raise `MeshError` (message starting with `label`) unless `mesh` is a `trimesh.Trimesh`
    with finite vertices, faces indexing them and at least one triangle of non-zero area."""
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshError(f"{label} is not a triangle mesh (got {type(mesh).__name__}); export "
                        f"the frame as a mesh with faces")
    _validate_arrays(mesh.vertices.view(np.ndarray), mesh.faces.view(np.ndarray), label)


DEFAULT_COLOUR = np.array([102, 102, 102, 255], dtype=np.uint8)


def _vertex_colours(geom) -> np.ndarray | None:
    """(n, 4) uint8 vertex colours of a geometry, textures sampled; None when it has none."""
    visual = getattr(geom, "visual", None)
    kind = getattr(visual, "kind", None)
    try:
        if kind == "texture":
            return np.asarray(visual.to_color().vertex_colors, dtype=np.uint8)
        if kind in ("vertex", "face"):
            return np.asarray(visual.vertex_colors, dtype=np.uint8)
    except Exception:  # a texture without an image, odd colour arrays: no colours
        return None
    return None


def _build(vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray | None):
    import trimesh

    return trimesh.Trimesh(vertices=vertices, faces=faces, vertex_colors=colours,
                           process=False, validate=False)


def _flatten(loaded):
    """One Trimesh from whatever a reader returned: a mesh, a list, or a scene (transforms
    applied, geometries concatenated, vertex colours kept)."""
    import trimesh

    if isinstance(loaded, trimesh.Trimesh) and getattr(loaded.visual, "kind", None) != "texture":
        return loaded
    if isinstance(loaded, trimesh.Scene):
        pieces = []
        for node in loaded.graph.nodes_geometry:
            transform, name = loaded.graph[node]
            geom = loaded.geometry.get(name)
            if isinstance(geom, trimesh.Trimesh):
                pieces.append((geom, np.asarray(transform, dtype=float)))
    elif isinstance(loaded, (list, tuple)):
        pieces = [(g, np.eye(4)) for g in loaded if isinstance(g, trimesh.Trimesh)]
    elif isinstance(loaded, trimesh.Trimesh):
        pieces = [(loaded, np.eye(4))]
    else:
        return loaded
    if not pieces:
        return None
    vertices, faces, colours, offset = [], [], [], 0
    for geom, transform in pieces:
        v = geom.vertices.view(np.ndarray)
        if not np.array_equal(transform, np.eye(4)):
            v = v @ transform[:3, :3].T + transform[:3, 3]
        vertices.append(v)
        faces.append(geom.faces.view(np.ndarray) + offset)
        colours.append(_vertex_colours(geom))
        offset += len(v)
    if all(c is None for c in colours):
        cols = None
    else:
        cols = np.concatenate([c if c is not None and len(c) == len(v)
                               else np.tile(DEFAULT_COLOUR, (len(v), 1))
                               for c, v in zip(colours, vertices)])
    return _build(np.concatenate(vertices), np.concatenate(faces), cols)


def _readonly_view(a: np.ndarray) -> np.ndarray:
    out = a.view(np.ndarray)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class _Frame:
    """One loaded frame: read-only arrays, metres z up.

    ``vertices (n, 3) float64``, ``faces (f, 3) int64``; ``colours (n, 4) uint8`` vertex
    colours (or ``(n, 3)``, opaque) or ``face_colours (f, 4) uint8`` or neither.
    """

    vertices: np.ndarray
    faces: np.ndarray
    colours: np.ndarray | None = None
    face_colours: np.ndarray | None = None

    @classmethod
    def of(cls, mesh) -> "_Frame":
        """Geometry and colours of a Trimesh (no copy)."""
        kind = getattr(mesh.visual, "kind", None)
        return cls(_readonly_view(mesh.vertices), _readonly_view(mesh.faces),
                   _readonly_view(mesh.visual.vertex_colors) if kind == "vertex" else None,
                   _readonly_view(mesh.visual.face_colors) if kind == "face" else None)

    def rgba(self) -> np.ndarray | None:
        """(n, 4) uint8 vertex colours, as trimesh stores them (opaque alpha), or None."""
        if self.colours is None or self.colours.shape[1] == 4:
            return self.colours
        out = np.full((len(self.colours), 4), 255, np.uint8)
        out[:, :3] = self.colours
        return out

    def mesh(self):
        """A fresh, independent Trimesh of this frame."""
        colours = None if self.colours is None else np.array(self.colours)
        out = _build(self.vertices.copy(), self.faces.copy(), colours)
        if self.face_colours is not None:
            out.visual.face_colors = self.face_colours.copy()
        return out


@dataclass(frozen=True, eq=False)
class _PlyFrame(_Frame):
    """A `_Frame` read by `mhvcsp.inputs.ply` (finite vertices, faces indexing them) with the
    largest side of its bounding box, input units."""

    extent: float = 0.0


def _copy(mesh):
    """A cheap independent copy of a loaded mesh: geometry and colours, no caches."""
    return _Frame.of(mesh).mesh()


def _read(path, colours: bool = True) -> "_Frame | trimesh.Trimesh | object":
    """The contents of one file: a `_Frame` (input units and axes) for common binary triangle
    PLY files (`mhvcsp.inputs.ply`, the same arrays as trimesh's reader; its colours only with
    `colours`), otherwise whatever trimesh's loader gives, flattened to one mesh where it can
    be."""
    if os.fspath(path).lower().endswith(".ply"):
        arrays = read_triangle_frame(path, colours=colours)
        if arrays is not None:
            vertices, faces, colours, extent = arrays
            return _PlyFrame(vertices, faces, colours, extent=extent)
    import trimesh

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return _flatten(trimesh.load(os.fspath(path), process=False))


def _unreadable(label: str, exc: Exception) -> MeshError:
    return MeshError(f"{label} cannot be read as a mesh ({type(exc).__name__}: {exc}); check "
                     f"that the file is complete and in a format trimesh reads")


def _load_frame(path: str | os.PathLike, *, units: str = "m", up: str = "z",
                frame: int | None = None, colours: bool = True, reader=None) -> _Frame:
    """`load_mesh` without building a Trimesh: the frame's read-only arrays (a common binary
    PLY file's colours only with `colours`). `reader` (without `colours`): ``path -> (n,)
    uint8 bytes or None``, the file read into a reused buffer (`MeshSequence._file_bytes`),
    tried first for a PLY file."""
    _check_units(units, up)
    label = _frame_label(path, frame)
    loaded = None
    try:
        # a common PLY file read by `reader` first: the checks below are made (two stat
        # calls, 24 us a frame of the interpreter's time in the MHVs' threads) only when
        # that fails, with the same outcome (a missing or empty file is not read by it)
        if reader is not None and not colours and os.fspath(path).lower().endswith(".ply"):
            data = reader(path)
            arrays = read_triangle_bytes(data) if data is not None else None
            if arrays is not None:
                loaded = _PlyFrame(arrays[0], arrays[1], arrays[2], extent=arrays[3])
    except Exception as exc:  # any reader failure is a bad input file
        raise _unreadable(label, exc) from exc
    if loaded is None:
        if not os.path.isfile(path):
            raise InputNotFoundError(f"{label} does not exist; check the frame files")
        if os.path.getsize(path) == 0:
            raise MeshError(f"{label} is empty (0 bytes) and has no triangles; the export or "
                            f"copy did not finish, re-export the frame")
        try:
            loaded = _read(path, colours)
        except Exception as exc:  # any reader failure is a bad input file
            raise _unreadable(label, exc) from exc
    m, identity = _transform3(units, up)
    if isinstance(loaded, _PlyFrame):
        # compiled: the area check and the conversion in place (the decoder's own array)
        from .plykernel import has_area, transform_in_place

        _validate_arrays(loaded.vertices, loaded.faces, label, extent=loaded.extent,
                         area=has_area)
        vertices = loaded.vertices
        if not identity:
            transform_in_place(vertices, m)
    else:
        validate_mesh(loaded, label)
        loaded = _Frame.of(loaded)
        vertices = loaded.vertices
        if not identity:
            vertices = np.ascontiguousarray(vertices) @ m.T
    return _Frame(_readonly_view(np.ascontiguousarray(vertices, dtype=np.float64)),
                  _readonly_view(np.ascontiguousarray(loaded.faces, dtype=np.int64)),
                  *(None if c is None else _readonly_view(c)
                    for c in (loaded.colours, loaded.face_colours)))


def load_mesh(path: str | os.PathLike, *, units: str = "m", up: str = "z",
              frame: int | None = None) -> "trimesh.Trimesh":
    """Read one frame file (any format trimesh reads) into metres, z up.

    Scenes with several geometries are concatenated with their transforms; textures are turned
    into vertex colours. `frame` only names the frame in error messages. Raises `MeshError`
    for unreadable, empty, truncated, non-finite or fully degenerate meshes. The mesh holds
    the file's geometry and vertex (or face) colours, nothing else.
    """
    return _load_frame(path, units=units, up=up, frame=frame).mesh()


def _scale_warning(vertices: np.ndarray, label: str, units: str) -> None:
    size = _extent(vertices)
    lo, hi = PLAUSIBLE_SIZE_M
    if lo <= size <= hi:
        return
    fits = [u for u, s in UNIT_SCALE.items() if lo <= size / UNIT_SCALE[units] * s <= hi]
    hint = f"; it fits units = {fits[-1]!r}" if fits and fits[-1] != units else ""
    warnings.warn(
        f"{label} is {size:g} m across after converting from {units!r}, not the size of a "
        f"person ({lo:g}-{hi:g} m); check the script's units{hint}",
        InputWarning, stacklevel=4,
    )


# ---------------------------------------------------------------------------------------
# sequences
# ---------------------------------------------------------------------------------------


class MeshSequence:
    """One part's frames: ``len(seq)``, ``seq[k] -> trimesh.Trimesh`` (metres, z up).

    Frames are loaded on demand and kept in an LRU cache of `cache_size` meshes (bounded
    memory for any length). ``seq[k]`` returns a fresh copy, so callers may transform it.
    Build one with `MeshSequence.from_source` (pattern or folder), the constructor (a list of
    files) or `MeshSequence.from_meshes` (in memory, already metres z up).
    """

    def __init__(self, files: Sequence[str | os.PathLike], *, name: str = "", units: str = "m",
                 up: str = "z", cache_size: int = 16):
        _check_units(units, up)
        if isinstance(cache_size, bool) or not isinstance(cache_size, int) or cache_size < 1:
            raise ValueError(f"cache_size must be a positive integer, got {cache_size!r}")
        self._files = tuple(f if isinstance(f, Path) else Path(f) for f in files)
        self._meshes = None  # in-memory frames (from_frames), or None for files
        self.name = name
        self.units = units
        self.up = up
        self.cache_size = cache_size
        self._init_cache()

    def _init_cache(self) -> None:
        self._cache: collections.OrderedDict[int, object] = collections.OrderedDict()
        self._lock = threading.Lock()
        self._buffers = threading.local()   # each thread's file buffer (`_file_bytes`)
        self._checked_scale = False
        self.loads = 0

    @classmethod
    def from_source(cls, source: str | os.PathLike, *, name: str = "", units: str = "m",
                    up: str = "z", cache_size: int = 16, what: str = "") -> "MeshSequence":
        """The frames of a pattern or folder (see `frame_files`); lists files, opens none."""
        return cls(frame_files(source, what=what), name=name, units=units, up=up,
                   cache_size=cache_size)

    @classmethod
    def from_meshes(cls, meshes: Iterable["trimesh.Trimesh"], *, name: str = "") -> "MeshSequence":
        """An in-memory sequence of meshes already in metres, z up (validated here)."""
        meshes = tuple(meshes)
        if not meshes:
            raise MeshError(f"sequence {name or '(unnamed)'} has no meshes; give at least one")
        for k, mesh in enumerate(meshes):
            validate_mesh(mesh, f"mesh {k} of sequence {name or '(unnamed)'}")
        return cls.from_frames(meshes, name=name)

    @classmethod
    def from_frames(cls, frames, *, name: str = "", cache_size: int = 16) -> "MeshSequence":
        """An in-memory sequence over `frames`: ``len(frames)`` meshes, ``frames[k]`` a
        `trimesh.Trimesh` already in metres, z up (a tuple, or an object building frames on
        demand and caching them itself). Nothing is validated here: `frames` answers for its
        meshes (`from_meshes` validates a list). ``path(k)`` is None; ``seq[k]`` is a copy."""
        seq = cls((), name=name, cache_size=cache_size)
        seq._meshes = frames
        seq._checked_scale = True
        return seq

    @property
    def frames(self):
        """What `from_meshes` or `from_frames` holds (``frames[k]`` is frame `k`, not copied);
        None for a sequence of files."""
        return self._meshes

    def __len__(self) -> int:
        return len(self._meshes) if self._meshes is not None else len(self._files)

    def frame_index(self, k) -> int:
        """Frame `k` as an index in ``0..len - 1`` (negative `k` counts from the end);
        `IndexError` outside the sequence, `TypeError` for a non-integer."""
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise TypeError(f"frame index must be an integer, got {type(k).__name__}")
        n = len(self)
        k = int(k)
        if not -n <= k < n:
            raise IndexError(f"frame {k} is outside sequence {self.name or '(unnamed)'} of "
                             f"{n} frames (0..{n - 1})")
        return k % n

    def path(self, k: int) -> Path | None:
        """The file of frame `k` (None for an in-memory sequence)."""
        k = self.frame_index(k)
        return None if self._meshes is not None else self._files[k]

    def __getitem__(self, k: int) -> "trimesh.Trimesh":
        k = self.frame_index(k)
        if self._meshes is not None:
            return _copy(self._meshes[k])
        return self._frame(k).mesh()

    def _frame(self, k: int) -> _Frame:
        with self._lock:
            frame = self._cache.get(k)
            if frame is not None:
                self._cache.move_to_end(k)
                return frame
        frame = _load_frame(self._files[k], units=self.units, up=self.up, frame=k)
        self._check_scale(frame, k)
        with self._lock:
            self._cache[k] = frame
            self._cache.move_to_end(k)
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return frame

    def _check_scale(self, frame: _Frame, k: int) -> None:
        """Count a load; the first loaded frame is checked for a plausible size."""
        with self._lock:
            self.loads += 1
            if not self._checked_scale:
                self._checked_scale = True
                _scale_warning(frame.vertices, _frame_label(self._files[k], k), self.units)

    def arrays(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices (n, 3) float, metres z up; faces (f, 3) int)`` of frame `k`: read-only
        views of the cached frame, no mesh is built (what voxelisation needs)."""
        k = self.frame_index(k)
        frame = _Frame.of(self._meshes[k]) if self._meshes is not None else self._frame(k)
        return frame.vertices, frame.faces

    def read_arrays(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """`arrays` of frame `k` read from its file now and not kept in the cache (colours
        not read): for a frame used once. The same arrays, checks and warnings as `arrays`."""
        k = self.frame_index(k)
        if self._meshes is not None:
            return self.arrays(k)
        with self._lock:
            frame = self._cache.get(k)
        if frame is None:
            frame = _load_frame(self._files[k], units=self.units, up=self.up, frame=k,
                                colours=False, reader=self._file_bytes)
            self._check_scale(frame, k)
        return frame.vertices, frame.faces

    def read_moments(self, k: int, directions: np.ndarray) -> tuple | None:
        """What `mhvcsp.volumes.frames` needs of frame `k`, read from its file now in one
        compiled pass (`mhvcsp.inputs.plykernel.decode_moments`), no array of faces made:
        ``(volume, moment (3,), area (3,), lo (3,), hi (3,), extents (n,))`` of the vertices
        in metres z up, as `read_arrays` would give them, or None when this fast path does not
        apply (a frame in memory, a file not in the common PLY layout or failing the reader's
        checks, the scale not yet checked): the caller then uses `read_arrays`, which gives
        the arrays or the error."""
        k = self.frame_index(k)
        if self._meshes is not None or not self._checked_scale:
            return None
        path = self._files[k]
        if not os.fspath(path).lower().endswith(".ply"):
            return None
        from .ply import body_layout, header_of
        from .plykernel import decode_moments

        data = self._file_bytes(path)
        parsed = None if data is None else header_of(data)
        layout = None if parsed is None else body_layout(parsed, len(data))
        if layout is None:
            return None
        m, identity = _transform3(self.units, self.up)
        data = data.view()
        data.flags.writeable = False   # the kernel's declared type, `decode_triangles`'s too
        code, *out = decode_moments(data, *layout, m, identity,
                                    np.ascontiguousarray(directions, dtype=np.float64))
        if code != 0:
            return None
        with self._lock:
            self.loads += 1
        return tuple(out)

    def _file_bytes(self, path) -> np.ndarray | None:
        """(n,) uint8: the bytes of file `path` in this thread's buffer of this sequence
        (reused from file to file: no fresh memory to fault in; valid until this thread's next
        read), or None when it cannot be read or grew while read."""
        buf = getattr(self._buffers, "data", None)
        try:
            with open(path, "rb", buffering=0) as fh:
                size = os.fstat(fh.fileno()).st_size
                if buf is None or len(buf) <= size:
                    buf = self._buffers.data = np.empty(size + size // 4 + 1, np.uint8)
                n = fh.readinto(memoryview(buf)[:size + 1])
        except OSError:
            return None
        return None if n is None or n > size else buf[:n]

    def __iter__(self):
        for k in range(len(self)):
            yield self[k]

    @property
    def cached(self) -> tuple[int, ...]:
        """Frames currently held in the cache, least recently used first."""
        with self._lock:
            return tuple(self._cache)

    def __getstate__(self):
        state = self.__dict__.copy()
        for key in ("_cache", "_lock", "_buffers"):
            state.pop(key, None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        checked = state.get("_checked_scale", False)
        self._init_cache()
        self._checked_scale = checked

    def __repr__(self) -> str:
        where = "in memory" if self._meshes is not None else (
            f"{self._files[0].parent}" if self._files else "no files")
        return f"MeshSequence(name={self.name!r}, frames={len(self)}, {where})"


# ---------------------------------------------------------------------------------------
# head tracks
# ---------------------------------------------------------------------------------------


def frame_root(mesh: "trimesh.Trimesh") -> np.ndarray:
    """(3,) float, metres: the fallback root of one frame for eye placement.

    x, y: the area-weighted centroid of the surface (independent of how densely the frame is
    tessellated); z: the frame's lowest vertex (its ground). The voxel root of METHOD.md is
    computed by `mhvcsp.volumes.mhv`; this one only places a fallback eye.
    """
    vertices = mesh.vertices.view(np.ndarray)
    tri = vertices[mesh.faces.view(np.ndarray)]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    centres = tri.mean(axis=1)
    xy = (centres[:, :2] * area[:, None]).sum(axis=0) / area.sum()
    return np.array([xy[0], xy[1], vertices[:, 2].min()])


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class HeadTrack:
    """Per-frame eye position and gaze of one actor.

    Attributes
    ----------
    eye : (n, 3) float, metres, z up
        Midpoint of the eyes.
    gaze : (n, 3) float
        Unit gaze direction.
    """

    eye: np.ndarray
    gaze: np.ndarray

    def __post_init__(self):
        eye = np.asarray(self.eye, dtype=float)
        gaze = np.asarray(self.gaze, dtype=float)
        if eye.ndim != 2 or eye.shape[1] != 3 or gaze.shape != eye.shape or len(eye) == 0:
            raise HeadTrackError(f"a head track needs eye and gaze arrays of the same shape "
                                 f"(n, 3), n >= 1; got {eye.shape} and {gaze.shape}")
        if not (np.isfinite(eye).all() and np.isfinite(gaze).all()):
            raise HeadTrackError("a head track has NaN or infinite values; give finite eye "
                                 "positions and gaze directions")
        norm = np.linalg.norm(gaze, axis=1)
        if (norm < 1e-12).any():
            raise HeadTrackError(f"a head track has a zero-length gaze at frame "
                                 f"{int(np.argmax(norm < 1e-12))}; give a direction")
        object.__setattr__(self, "eye", _readonly(eye))
        object.__setattr__(self, "gaze", _readonly(gaze / norm[:, None]))

    def __len__(self) -> int:
        return len(self.eye)

    @classmethod
    def from_csv(cls, path: str | os.PathLike, *, units: str = "m", up: str = "z",
                 n_frames: int | None = None) -> "HeadTrack":
        """Read a CSV with the header ``frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z``.

        Columns may come in any order; frames must be 0..n-1, each once (rows in any order).
        Eyes are converted from `units` and the `up` axis, gazes rotated and normalised. With
        `n_frames` the track must have exactly that many frames.
        """
        _check_units(units, up)
        path = Path(path)
        if not path.is_file():
            raise InputNotFoundError(f"head track {path} does not exist; fix the path or drop "
                                     f"'head' from the script to use gaze and eye_height")
        try:
            with open(path, newline="", encoding="utf-8-sig") as fh:
                rows = [r for r in csv.reader(fh)]
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise HeadTrackError(f"head track {path} cannot be read as CSV ({exc}); save it as "
                                 f"UTF-8 text with the header {','.join(HEAD_COLUMNS)}") from exc
        rows = [(i + 1, r) for i, r in enumerate(rows) if any(c.strip() for c in r)]
        if not rows:
            raise HeadTrackError(f"head track {path} is empty; it needs the header "
                                 f"{','.join(HEAD_COLUMNS)} and one row per frame")
        header = [c.strip() for c in rows[0][1]]
        for col in header:
            if col not in HEAD_COLUMNS:
                raise HeadTrackError(f"head track {path} has the unknown column {col!r}"
                                     f"{suggest(col, HEAD_COLUMNS)}; the header must be "
                                     f"{','.join(HEAD_COLUMNS)}")
        missing = [c for c in HEAD_COLUMNS if c not in header]
        if missing or len(set(header)) != len(header):
            what = f"lacks the column(s) {', '.join(missing)}" if missing else "repeats a column"
            raise HeadTrackError(f"head track {path} {what}; the header must be "
                                 f"{','.join(HEAD_COLUMNS)}")
        order = [header.index(c) for c in HEAD_COLUMNS]
        data = rows[1:]
        if not data:
            raise HeadTrackError(f"head track {path} has a header but no rows; add one row per "
                                 f"frame")
        frames = np.empty(len(data), dtype=np.int64)
        values = np.empty((len(data), 6))
        for r, (line, row) in enumerate(data):
            if len(row) != len(header):
                raise HeadTrackError(f"head track {path} line {line} has {len(row)} values, "
                                     f"the header has {len(header)}; fix that row")
            cells = [row[i].strip() for i in order]
            try:
                frames[r] = int(cells[0])
            except ValueError:
                raise HeadTrackError(f"head track {path} line {line}: frame {cells[0]!r} is not "
                                     f"an integer; number frames 0, 1, 2, ...") from None
            try:
                values[r] = [float(c) for c in cells[1:]]
            except ValueError:
                raise HeadTrackError(f"head track {path} line {line} (frame {frames[r]}) has a "
                                     f"value that is not a number; fix that row") from None
            if not np.isfinite(values[r]).all():
                raise HeadTrackError(f"head track {path} line {line} (frame {frames[r]}) has a "
                                     f"NaN or infinite value; fix that row")
            if np.linalg.norm(values[r, 3:]) < 1e-12:
                raise HeadTrackError(f"head track {path} line {line}: frame {frames[r]} has a "
                                     f"zero-length gaze; give its gaze direction")
        idx = np.argsort(frames, kind="stable")
        frames, values = frames[idx], values[idx]
        dup = np.flatnonzero(np.diff(frames) == 0)
        if dup.size:
            raise HeadTrackError(f"head track {path} has frame {frames[dup[0]]} twice; keep one "
                                 f"row per frame")
        expected = n_frames if n_frames is not None else int(frames[-1]) + 1
        present = set(frames.tolist())
        gap = next((k for k in range(expected) if k not in present), None)
        if gap is not None:
            raise HeadTrackError(f"head track {path} has no row for frame {gap}; frames must be "
                                 f"0..{expected - 1}, one row each")
        if frames[-1] >= expected or frames[0] < 0:
            bad = frames[-1] if frames[-1] >= expected else frames[0]
            raise HeadTrackError(f"head track {path} has frame {bad}, outside the capture's "
                                 f"frames 0..{expected - 1}; remove that row")
        eye = convert_points(values[:, :3], units=units, up=up)
        gaze = convert_directions(values[:, 3:], up=up)
        return cls(eye=eye, gaze=gaze)

    @classmethod
    def constant(cls, n: int, gaze, eye_height: float, roots, *, units: str = "m",
                 up: str = "z") -> "HeadTrack":
        """The fallback track: eye `eye_height` above each frame's root, gaze constant.

        Parameters
        ----------
        n : int
            Number of frames.
        gaze : (3,) float
            Gaze direction in the input axes (`up`); rotated and normalised.
        eye_height : float
            In the input `units`.
        roots : (n, 3) float, metres, z up
            Per-frame roots (see `frame_root`: surface centroid in xy, lowest point in z).
        """
        _check_units(units, up)
        roots = np.asarray(roots, dtype=float)
        if roots.shape != (n, 3):
            raise HeadTrackError(f"constant head track: roots must have shape ({n}, 3), got "
                                 f"{roots.shape}")
        if not (isinstance(eye_height, (int, float)) and math.isfinite(eye_height)
                and eye_height > 0):
            raise HeadTrackError(f"constant head track: eye_height must be a positive number "
                                 f"of {units}, got {eye_height!r}")
        g = convert_directions(np.asarray(gaze, dtype=float), up=up)[0]
        eye = roots.copy()
        eye[:, 2] += eye_height * UNIT_SCALE[units]
        return cls(eye=eye, gaze=np.tile(g, (n, 1)))


# ---------------------------------------------------------------------------------------
# actors
# ---------------------------------------------------------------------------------------


class Actor:
    """One captured actor: its parts, head track and per-frame facing.

    Parameters
    ----------
    name : str
    parts : dict[str, MeshSequence]
        ``"body"`` first (reordered if needed); all parts must have the same length.
    head : HeadTrack, optional
        Without one, `head` is built on first use by `HeadTrack.constant` from
        `fallback_gaze` (metres z up axes) and `eye_height` (metres), placing the eye above
        every frame's `root` (this opens every body frame once).
    """

    def __init__(self, name: str, parts: dict[str, MeshSequence], head: HeadTrack | None = None,
                 *, fallback_gaze=(1.0, 0.0, 0.0), eye_height: float = 1.6):
        if not parts:
            raise MeshError(f"actor {name} has no parts; give at least its body frames")
        if "body" not in parts:
            raise MeshError(f"actor {name} has no part 'body' (parts: {sorted(parts)}); name "
                            f"its main frames 'body'")
        self.name = name
        self.parts = {"body": parts["body"], **{k: v for k, v in parts.items() if k != "body"}}
        n = len(self.parts["body"])
        for part, seq in self.parts.items():
            if len(seq) != n:
                raise MeshError(f"actor {name}: part {part!r} has {len(seq)} frames but 'body' "
                                f"has {n}; every part needs one mesh per frame")
        if head is not None and len(head) != n:
            raise HeadTrackError(f"actor {name}: the head track has {len(head)} frames but the "
                                 f"meshes have {n}; give one row per frame")
        g = np.asarray(fallback_gaze, dtype=float).reshape(3)
        if not np.isfinite(g).all() or np.hypot(g[0], g[1]) < 1e-12:
            raise HeadTrackError(f"actor {name}: fallback gaze {g.tolist()} has no horizontal "
                                 f"component; give a direction such as (1, 0, 0)")
        self.n_frames = n
        self._head = head
        self._fallback_gaze = g / np.linalg.norm(g)
        self._eye_height = float(eye_height)
        self._roots: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return self.n_frames

    def __repr__(self) -> str:
        kind = "head track" if self._head is not None else "constant gaze"
        return f"Actor({self.name!r}, frames={self.n_frames}, parts={list(self.parts)}, {kind})"

    @property
    def has_head_track(self) -> bool:
        return self._head is not None

    def _part_list(self, parts) -> list[str]:
        if parts is None or parts == "*":
            return list(self.parts)
        names = [parts] if isinstance(parts, str) else list(parts)
        for p in names:
            if p not in self.parts:
                raise KeyError(f"actor {self.name} has no part {p!r}"
                               f"{suggest(p, self.parts)}; it has {list(self.parts)}")
        return names

    def mesh(self, k: int, parts: str | Sequence[str] | None = None) -> "trimesh.Trimesh":
        """The union (concatenation) of the named parts at frame `k`; None = every part."""
        meshes = [self.parts[p][k] for p in self._part_list(parts)]
        return meshes[0] if len(meshes) == 1 else _flatten(meshes)

    def root(self, k: int) -> np.ndarray:
        """(3,) float, metres: `frame_root` of the body at frame `k` (cached)."""
        k = self.parts["body"].frame_index(k)
        if k not in self._roots:
            self._roots[k] = frame_root(self.parts["body"][k])
        return self._roots[k]

    def check_frames(self, progress=None) -> int:
        """Open every frame of every part once (raising `MeshError` on the first bad one).

        `progress`, if given, is called with ``(done, total)``. Returns the number of files.
        Loads the files directly, so the caches are left as they were.
        """
        total = self.n_frames * len(self.parts)
        done = 0
        for seq in self.parts.values():
            for k in range(len(seq)):
                if seq._meshes is None:
                    frame = _load_frame(seq.path(k), units=seq.units, up=seq.up, frame=k)
                    if k == 0:
                        _scale_warning(frame.vertices, _frame_label(seq.path(k), k), seq.units)
                done += 1
                if progress is not None:
                    progress(done, total)
        return done

    @cached_property
    def head(self) -> HeadTrack:
        """The head track, or the constant fallback (opens every body frame once)."""
        if self._head is not None:
            return self._head
        roots = np.array([self.root(k) for k in range(self.n_frames)])
        return HeadTrack.constant(self.n_frames, self._fallback_gaze, self._eye_height, roots)

    @cached_property
    def facings(self) -> np.ndarray:
        """(n, 2) float: unit facing per frame, the gaze projected on the ground.

        A frame whose gaze is vertical takes the facing of the nearest frame that has one.
        """
        if self._head is None:
            f = self._fallback_gaze[:2] / np.hypot(*self._fallback_gaze[:2])
            out = np.tile(f, (self.n_frames, 1))
        else:
            flat = self._head.gaze[:, :2]
            norm = np.hypot(flat[:, 0], flat[:, 1])
            ok = norm > 1e-6
            if not ok.any():
                raise HeadTrackError(f"actor {self.name}: the gaze is vertical in every frame, "
                                     f"so there is no facing; check the head track's up axis")
            good = np.flatnonzero(ok)
            nearest = good[np.abs(np.arange(self.n_frames)[:, None] - good[None]).argmin(axis=1)]
            out = flat[nearest] / norm[nearest, None]
        out.setflags(write=False)
        return out

    def facing(self, k: int) -> np.ndarray:
        """(2,) float: unit facing at frame `k` (gaze projected on the ground)."""
        return self.facings[self.parts["body"].frame_index(k)]
