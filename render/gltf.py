"""The edited scene of a finished run as one glTF binary (.glb): one node per actor and frame.

Frames change topology, so there are no morph targets: every timeline frame of every actor is
a node ``A_0012`` whose matrix is that frame's edit transform (capture -> edited scene, metres)
and whose one child ``A_0012/mesh`` holds the actor's mesh of that source frame (all parts,
vertex colours kept; parts without colours get the actor's flat colour) under its
de-quantisation matrix. A source frame shown at several timeline frames is stored once.
The scene root ``mhvcsp`` turns the toolkit's z-up into glTF's y-up.

Attributes are quantised (KHR_mesh_quantization): positions to 14 bits per axis over the
mesh's box (0.12 mm for a 2 m person; stored as 16-bit), normals 8-bit (optional), colours 8-bit RGBA (sRGB values stored
linear, as glTF wants). With ``compress=True`` every buffer view is also meshopt-coded
(EXT_meshopt_compression; the `meshoptimizer` package, extra ``viewer``), which three.js and
gltfpack decode; ``compress=False`` writes the quantised buffers as they are (Blender's
importer reads those).

Every node also has a STEP scale animation (1 on its frame, 0 elsewhere), so tools that play
glTF animations show the sequence; the viewer ignores it and toggles node visibility instead.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["write_glb", "actor_frame_mesh", "meshopt_available", "Z_UP_TO_Y_UP"]

# glTF is y-up: (x, y, z) -> (x, z, -y)
Z_UP_TO_Y_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=float)


def meshopt_available() -> bool:
    """True when the `meshoptimizer` package (meshopt compression) can be imported."""
    try:
        import meshoptimizer  # noqa: F401
    except Exception:  # a missing or broken build: fall back to plain quantised buffers
        return False
    return True


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


_LINEAR_BYTE = np.round(255 * _srgb_to_linear(np.arange(256) / 255.0)).astype(np.uint8)


def actor_frame_mesh(scene, actor: str, source: int):
    """(vertices (n, 3) float64 metres, faces (m, 3) int64, colours (n, 4) uint8 sRGB) of the
    union of `actor`'s parts at its capture frame `source`, in capture coordinates."""
    from .scene import ACTOR_COLORS, DEFAULT_COLOR

    verts, faces, cols, base = [], [], [], 0
    for i, (part, seq) in enumerate(scene.actors[actor].parts.items()):
        mesh = seq[int(source)]
        v = np.asarray(mesh.vertices, dtype=np.float64)
        vc = getattr(mesh.visual, "vertex_colors", None) if getattr(mesh.visual, "kind", None) == "vertex" else None
        if vc is not None and len(vc) == len(v):
            c = np.asarray(vc, dtype=np.uint8)[:, :4]
        else:
            shade = 1.0 if i == 0 else 0.6
            rgb = np.round(255 * shade * np.asarray(ACTOR_COLORS.get(actor, DEFAULT_COLOR))).astype(np.uint8)
            c = np.tile(np.append(rgb, 255).astype(np.uint8), (len(v), 1))
        verts.append(v)
        faces.append(np.asarray(mesh.faces, dtype=np.int64) + base)
        cols.append(c)
        base += len(v)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(cols)


class _Builder:
    """Buffer views, accessors and the binary chunk of one glb."""

    def __init__(self, compress: bool):
        self.compress = compress
        self.bin = bytearray()
        self.fallback = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []
        if compress:
            import meshoptimizer

            meshoptimizer.encode_vertex_version(0)  # the version EXT_meshopt_compression defines
            meshoptimizer.encode_index_version(1)
            self._mo = meshoptimizer

    def _append(self, data: bytes) -> int:
        while len(self.bin) % 4:
            self.bin.append(0)
        off = len(self.bin)
        self.bin += data
        return off

    def view(self, array: np.ndarray, *, stride: int, index: bool = False) -> int:
        """A buffer view of `array` (count rows of `stride` bytes, or a flat index array)."""
        raw = np.ascontiguousarray(array).tobytes()
        count = len(array) if not index else array.size
        view: dict = {"byteLength": len(raw), "target": 34963 if index else 34962}
        if not index:
            view["byteStride"] = stride
        if self.compress:
            if index:
                enc = self._mo.encode_index_buffer(array.astype(np.uint32).reshape(-1), count,
                                                   int(array.max()) + 1 if count else 0)
                mode = "TRIANGLES"
            else:
                enc = self._mo.encode_vertex_buffer(np.ascontiguousarray(array).view(np.uint8).reshape(count, stride),
                                                    count, stride)
                mode = "ATTRIBUTES"
            off = self._append(enc)
            view.update(buffer=1, byteOffset=self.fallback)
            self.fallback += (len(raw) + 3) // 4 * 4
            view["extensions"] = {"EXT_meshopt_compression": {
                "buffer": 0, "byteOffset": off, "byteLength": len(enc), "byteStride": stride,
                "count": count, "mode": mode}}
        else:
            view.update(buffer=0, byteOffset=self._append(raw))
        self.views.append(view)
        return len(self.views) - 1

    def accessor(self, view: int, component: int, count: int, kind: str, *, normalized=False,
                 lo=None, hi=None) -> int:
        acc = {"bufferView": view, "componentType": component, "count": int(count), "type": kind}
        if normalized:
            acc["normalized"] = True
        if lo is not None:
            acc["min"], acc["max"] = [float(x) for x in lo], [float(x) for x in hi]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def raw_accessor(self, values: np.ndarray, kind: str) -> int:
        """A float32 accessor stored plainly (animation data)."""
        values = np.ascontiguousarray(values, dtype=np.float32)
        off = self._append(values.tobytes())
        self.views.append({"buffer": 0, "byteOffset": off, "byteLength": values.nbytes})
        n = len(values)
        lo = values.reshape(n, -1).min(axis=0) if kind == "SCALAR" else None
        hi = values.reshape(n, -1).max(axis=0) if kind == "SCALAR" else None
        return self.accessor(len(self.views) - 1, 5126, n, kind, lo=lo, hi=hi)


def _optimise(faces: np.ndarray, n_vertices: int, mo) -> tuple[np.ndarray, np.ndarray]:
    """Faces reordered for the vertex cache and a vertex order for fetch (better compression).
    The FIFO cache model: 4x faster than meshoptimizer's default, the encoded indices ~15 %
    larger."""
    idx = faces.astype(np.uint32).reshape(-1)
    opt = np.zeros_like(idx)
    mo.optimize_vertex_cache_fifo(opt, idx, len(idx), n_vertices, 16)
    remap = np.zeros(n_vertices, dtype=np.uint32)
    mo.optimize_vertex_fetch_remap(remap, opt, len(opt), n_vertices)
    return opt.reshape(-1, 3), remap


POSITION_BITS = 14


def _mesh_primitive(b: _Builder, verts, faces, cols, with_normals: bool) -> tuple[dict, np.ndarray]:
    """Add one mesh; return (primitive, de-quantisation matrix (4, 4))."""
    from .scene import vertex_normals

    normals = vertex_normals(verts, faces) if with_normals else np.zeros((len(verts), 3), np.float32)
    if b.compress and len(faces):
        faces, remap = _optimise(faces, len(verts), b._mo)
        used = remap != np.uint32(0xFFFFFFFF)
        order = np.empty(int(used.sum()), dtype=np.int64)
        order[remap[used]] = np.nonzero(used)[0]
        verts, normals, cols = verts[order], normals[order], cols[order]
        faces = remap[faces].astype(np.int64)
    lo = verts.min(axis=0) if len(verts) else np.zeros(3)
    top = 2 ** POSITION_BITS - 1
    step = max(float((verts.max(axis=0) - lo).max()) if len(verts) else 0.0, 1e-6) / top
    q = np.zeros((len(verts), 4), dtype=np.uint16)
    q[:, :3] = np.clip(np.round((verts - lo) / step), 0, top)
    nq = np.zeros((len(verts), 4), dtype=np.int8)
    nq[:, :3] = np.clip(np.round(normals * 127.0), -127, 127)
    cq = np.concatenate([_LINEAR_BYTE[cols[:, :3]], cols[:, 3:4]], axis=1)   # sRGB bytes -> linear
    n = len(verts)
    index_type = 5123 if n < 65536 else 5125
    fidx = faces.astype(np.uint16 if index_type == 5123 else np.uint32).reshape(-1)
    attrs = {
        "POSITION": b.accessor(b.view(q, stride=8), 5123, n, "VEC3",
                               lo=q[:, :3].min(axis=0) if n else [0] * 3, hi=q[:, :3].max(axis=0) if n else [0] * 3),
        **({"NORMAL": b.accessor(b.view(nq, stride=4), 5120, n, "VEC3", normalized=True)} if with_normals else {}),
        "COLOR_0": b.accessor(b.view(cq, stride=4), 5121, n, "VEC4", normalized=True),
    }
    ind = b.accessor(b.view(fidx, stride=fidx.itemsize, index=True), index_type, fidx.size, "SCALAR")
    dq = np.diag([step, step, step, 1.0])
    dq[:3, 3] = lo
    return {"attributes": attrs, "indices": ind, "material": 0, "mode": 4}, dq


def _matrix(m: np.ndarray) -> list[float]:
    """glTF's column-major 16 numbers of a (4, 4) matrix."""
    return [float(x) for x in np.round(np.asarray(m, dtype=float).T.reshape(-1), 9)]


def write_glb(scene, path, *, frames: range | None = None, compress: bool | None = None,
              normals: bool = True, fps: float = 25.0,
              progress: Callable[[str, int, int], None] | None = None) -> dict:
    """Write the edited scene of `scene` (a `render.run.RunScene`) to `path` (.glb).

    `frames` (default all) limits it to those timeline frames (the viewer loads its scene in
    such pieces, so that the first one is drawn before the rest has arrived).
    `compress` None uses meshopt compression when the `meshoptimizer` package is installed.
    `normals` False leaves out the vertex normals (a third of the compressed size; the viewer
    computes them when it first shows a frame).
    Returns figures: ``{"bytes", "meshes", "triangles", "nodes", "compressed"}``.
    """
    if compress is None:
        compress = meshopt_available()
    b = _Builder(bool(compress))
    run = scene.run
    sel = range(run.n_frames) if frames is None else frames
    meshes, mesh_of, dequant, tris = [], {}, {}, 0
    nodes: list[dict] = [{"name": "mhvcsp", "matrix": _matrix(Z_UP_TO_Y_UP), "children": []}]
    jobs = [(a, int(k)) for a in run.actors for k in sorted(set(run.source[a][list(sel)].tolist()))]
    every = max(1, len(jobs) // 10)
    for i, (a, k) in enumerate(jobs):
        if progress and i % every == 0:
            progress("glTF meshes", i, len(jobs))
        v, f, c = actor_frame_mesh(scene, a, k)
        prim, dq = _mesh_primitive(b, v, f, c, normals)
        tris += len(f)
        mesh_of[(a, k)] = len(meshes)
        dequant[(a, k)] = dq
        meshes.append({"name": f"{a}_source_{k:04d}", "primitives": [prim]})
    if progress:
        progress("glTF meshes", len(jobs), len(jobs))
    channels, samplers = [], []
    dt = 1.0 / float(fps)
    for a in run.actors:
        for t in sel:
            k = int(run.source[a][t])
            frame = len(nodes)
            nodes.append({"name": f"{a}_{t:04d}", "matrix": _matrix(run.transform[a][t]),
                          "children": [frame + 1],
                          "extras": {"actor": a, "frame": t, "source": k}})
            nodes.append({"name": f"{a}_{t:04d}/mesh", "mesh": mesh_of[(a, k)],
                          "matrix": _matrix(dequant[(a, k)])})
            nodes[0]["children"].append(frame)
            times = sorted({0.0, t * dt, (t + 1) * dt})
            scale = [[1.0] * 3 if abs(x - t * dt) < 1e-9 else [0.0] * 3 for x in times]
            if t == 0:
                times, scale = [0.0, dt], [[1.0] * 3, [0.0] * 3]
            samplers.append({"input": b.raw_accessor(np.array(times), "SCALAR"),
                             "output": b.raw_accessor(np.array(scale), "VEC3"), "interpolation": "STEP"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": frame, "path": "scale"}})
    # the animation's scale cannot be combined with "matrix": such nodes take TRS instead
    for node in nodes[1:]:
        if "mesh" not in node:
            m = np.asarray(node.pop("matrix"), dtype=float).reshape(4, 4).T
            node["translation"] = [float(x) for x in np.round(m[:3, 3], 9)]
            node["rotation"] = _quaternion(m[:3, :3])
    used = ["KHR_mesh_quantization"] + (["EXT_meshopt_compression"] if b.compress else [])
    gltf = {
        "asset": {"version": "2.0", "generator": "mhvcsp render.gltf"},
        "extensionsUsed": used,
        "extensionsRequired": used,
        "scene": 0,
        "scenes": [{"name": "edited", "nodes": [0]}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": [{"name": "capture", "doubleSided": True,
                       "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0,
                                                "roughnessFactor": 1.0}}],
        "animations": [{"name": "timeline", "channels": channels, "samplers": samplers}],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": 0}],
    }
    while len(b.bin) % 4:
        b.bin.append(0)
    gltf["buffers"][0]["byteLength"] = len(b.bin)
    if b.compress:
        gltf["buffers"].append({"byteLength": b.fallback, "extensions": {"EXT_meshopt_compression": {"fallback": True}}})
    text = json.dumps(gltf, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    total = 12 + 8 + len(text) + 8 + len(b.bin)
    with open(path, "wb") as fh:
        fh.write(struct.pack("<III", 0x46546C67, 2, total))
        fh.write(struct.pack("<II", len(text), 0x4E4F534A))
        fh.write(text)
        fh.write(struct.pack("<II", len(b.bin), 0x004E4942))
        fh.write(bytes(b.bin))
    return {"bytes": total, "meshes": len(meshes), "triangles": tris, "nodes": len(nodes),
            "compressed": b.compress}


def _quaternion(r: np.ndarray) -> list[float]:
    """(x, y, z, w) unit quaternion of a rotation matrix (3, 3)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(r, dtype=float)).as_quat()
    return [float(x) for x in np.round(q, 9)]
