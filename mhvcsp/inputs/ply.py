"""A fast reader for the common layout of binary PLY triangle meshes.

Capture tools (and ``mhvcsp synth``) mostly write binary little-endian PLY with float ``x, y, z``
(optionally uchar ``red, green, blue[, alpha]``) per vertex and one list property of exactly
three vertex indices per face. For that layout `read_triangle_ply` maps the file with
`numpy.frombuffer` instead of going through trimesh's general PLY reader (several times
faster on a 30k-triangle frame). It returns the arrays trimesh's reader would hand to
``trimesh.Trimesh``, value for value; for any other file (ASCII, big-endian, quads or mixed
polygons, normals, texture coordinates, extra elements or properties, a size that does not
match the header, non-finite coordinates, indices out of range) it returns None and the
caller falls back to trimesh, so every message about a bad file stays trimesh's.
"""
from __future__ import annotations

import os

import numpy as np
from numpy.lib.recfunctions import structured_to_unstructured

__all__ = ["HEAD_BYTES", "PlyArrays", "body_layout", "header_of", "read_triangle_bytes", "read_triangle_frame",
           "read_triangle_ply"]

PlyArrays = tuple  # (vertices (n, 3) float64, faces (f, 3) int64, colours (n, 3|4) uint8 | None)

_FLOATS = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}
_UCHAR = ("uchar", "uint8")
_COUNTS = {"uchar": "u1", "uint8": "u1", "char": "i1", "int8": "i1", "ushort": "<u2",
           "uint16": "<u2", "short": "<i2", "int16": "<i2", "uint": "<u4", "uint32": "<u4",
           "int": "<i4", "int32": "<i4"}
_INDICES = {"int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4"}
_COLOURS = ("red", "green", "blue", "alpha")
_MAX_HEADER = 1 << 16


def _header(data: bytes):
    """``(header bytes, vertex count, vertex dtype, colour names, face count, face dtype)`` of
    the supported layout, or None."""
    end = data.find(b"end_header", 0, _MAX_HEADER)
    if end < 0:
        return None
    stop = data.find(b"\n", end)
    if stop < 0:
        return None
    try:
        lines = data[:stop].decode("utf-8").split("\n")
    except UnicodeDecodeError:
        return None
    if len(lines) < 3 or lines[0] != "ply" or lines[1] != "format binary_little_endian 1.0":
        return None
    elements: list[list] = []
    for n, raw in enumerate(lines[2:], start=2):
        tokens = raw.split()
        if not tokens or raw != raw.strip():
            return None
        if "end_header" in tokens:  # trimesh stops at the first line holding this token
            if raw != "end_header" or n != len(lines) - 1:
                return None
            break
        if "texturefile" in raw.lower():
            return None
        head = tokens[0]
        if head in ("comment", "obj_info"):
            continue
        if (head == "element" and len(tokens) == 3 and tokens[2].isascii()
                and tokens[2].isdigit()):
            elements.append([tokens[1], int(tokens[2]), []])
        elif head == "property" and elements:
            elements[-1][2].append(tokens[1:])
        else:
            return None
    else:
        return None
    if [e[0] for e in elements] != ["vertex", "face"]:
        return None
    (_, n_vertices, vprops), (_, n_faces, fprops) = elements
    if n_vertices == 0 or n_faces == 0 or len(vprops) < 3:
        return None
    if any(len(p) != 2 for p in vprops) or [p[1] for p in vprops[:3]] != ["x", "y", "z"]:
        return None
    kinds = {_FLOATS.get(p[0]) for p in vprops[:3]}
    if len(kinds) != 1 or None in kinds:
        return None
    colours = [p[1] for p in vprops[3:]]
    if colours and (colours not in (list(_COLOURS[:3]), list(_COLOURS))
                    or any(p[0] not in _UCHAR for p in vprops[3:])):
        return None
    real = kinds.pop()
    vdtype = np.dtype([(c, real) for c in "xyz"] + [(c, "u1") for c in colours])
    if len(fprops) != 1 or len(fprops[0]) != 4 or fprops[0][0] != "list":
        return None
    count, index = _COUNTS.get(fprops[0][1]), _INDICES.get(fprops[0][2])
    if count is None or index is None:
        return None
    fdtype = np.dtype([("n", count), ("i", index, (3,))])
    return stop + 1, n_vertices, vdtype, colours, n_faces, fdtype


def read_triangle_ply(path: str | os.PathLike) -> PlyArrays | None:
    """The arrays of a binary little-endian triangle PLY file, or None for any other file.

    Returns
    -------
    vertices : (n, 3) float64
        As stored (input units and axes, not converted).
    faces : (f, 3) int64
    colours : (n, 3) or (n, 4) uint8, or None
        The ``red, green, blue[, alpha]`` columns when the file has them (a read-only view
        of the file's bytes).

    The vertices are finite and the faces index them (otherwise None).
    """
    out = read_triangle_frame(path)
    return None if out is None else out[:3]


def read_triangle_frame(path: str | os.PathLike, *, colours: bool = True) -> tuple | None:
    """`read_triangle_ply` and the largest side of the vertices' bounding box (input units):
    ``(vertices, faces, colours, extent)``, or None. One compiled pass over the file's bytes
    (`mhvcsp.inputs.plykernel`). Without `colours` the colours are None (not looked at)."""
    with open(path, "rb") as fh:
        data = fh.read()
    return _decode(data, _header(data), colours)


def read_triangle_bytes(data: np.ndarray) -> tuple | None:
    """`read_triangle_frame` without colours of a file's bytes ``(n,) uint8`` (a buffer the
    caller reuses: nothing returned refers to it), or None as there, or when the header does
    not end within the first `HEAD_BYTES` (then `read_triangle_frame` answers)."""
    parsed = header_of(data)
    if parsed is None:
        return None
    view = data.view()
    view.flags.writeable = False   # the kernel's declared type
    return _decode(view, parsed, False)


HEAD_BYTES = 4096
"""Bytes of a file that hold a usual PLY header (`header_of`)."""


def header_of(data: np.ndarray) -> tuple | None:
    """The supported layout's ``(body start, vertex count, vertex dtype, colour names, face
    count, face dtype)`` of a file's bytes ``(n,) uint8``, or None (another layout, or a
    header not ending within the first `HEAD_BYTES`)."""
    head = bytes(data[:HEAD_BYTES])
    parsed = _header(head)
    return None if parsed is None or parsed[0] >= len(head) else parsed


def body_layout(parsed: tuple, size: int) -> tuple | None:
    """The compiled decoders' layout arguments ``(start, vertex count, vertex bytes, coordinate
    bytes, face count, face bytes, count bytes (negative: signed), signed indices)`` of a
    `header_of` result `parsed` and a file of `size` bytes, or None when the body's size is
    not what the header says."""
    start, nv, vdtype, _, nf, fdtype = parsed
    if size - start != nv * vdtype.itemsize + nf * fdtype.itemsize:
        return None
    count = fdtype["n"]
    return (start, nv, vdtype.itemsize, vdtype["x"].itemsize, nf, fdtype.itemsize,
            count.itemsize * (-1 if count.kind == "i" else 1), fdtype["i"].base.kind == "i")


def _decode(data, parsed, colours: bool) -> tuple | None:
    """`read_triangle_frame` of the file's bytes `data` (bytes or read-only uint8) and their
    `_header` `parsed`; the colours are a view of `data`."""
    from .plykernel import decode_triangles

    if parsed is None:
        return None
    layout = body_layout(parsed, len(data))
    if layout is None:
        return None
    start, nv, vdtype, names = parsed[:4]
    buf = np.frombuffer(data, np.uint8) if isinstance(data, bytes) else data
    vertices, faces, lo, hi, ok = decode_triangles(buf, *layout)
    if not ok:
        return None
    cols = None
    if names and colours:
        vert = np.frombuffer(data, dtype=vdtype, count=nv, offset=start)
        cols = structured_to_unstructured(vert[names])  # a view
    return vertices, faces, cols, float((hi - lo).max())
