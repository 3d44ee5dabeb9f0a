"""Scenes of one timeline frame and the reusable off-screen `Renderer`.

A frame is a list of `SceneItem` (a trimesh in its own coordinates, the 4x4 transform into the
edited scene, a colour or the mesh's vertex colours). The `Renderer` owns one OSMesa context for
a whole sequence: `set_frame` uploads the frame's meshes once (reusing the scene nodes, only
their meshes are replaced), then `render` draws it from any number of cameras. Shading is a
deterministic two-sided Lambert (ambient plus one key directional light, no shadows) over a
checker ground plane at z = 0.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from . import osmesa  # noqa: F401  (OSMesa before any OpenGL import)
from .camera import Camera

__all__ = ["SceneItem", "HeadCut", "Renderer", "RenderedView", "ACTOR_COLORS", "checker_ground", "vertex_normals"]

# flat colours of actors without vertex colours: A warm, B cool, then more
ACTOR_COLORS = {
    "A": (0.85, 0.42, 0.25),
    "B": (0.25, 0.50, 0.85),
    "C": (0.35, 0.70, 0.35),
    "D": (0.75, 0.65, 0.25),
}
DEFAULT_COLOR = (0.7, 0.7, 0.7)


@dataclass(frozen=True, eq=False)
class SceneItem:
    """One mesh of one frame.

    Attributes
    ----------
    name : str
        Stable name over the sequence (``"A"``, ``"A/sword"``); the node of that name is reused.
    mesh : trimesh.Trimesh
        Vertices in metres, in the item's own coordinates.
    transform : (4, 4) float
        Rigid map of the mesh into the scene.
    color : (3,) float in [0, 1] or None
        Flat colour; ``None`` uses the mesh's vertex colours, or a colour chosen from the
        first letter of `name` when it has none.
    """

    name: str
    mesh: object
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))
    color: tuple | None = None

    def __post_init__(self):
        t = np.asarray(self.transform, dtype=float)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise ValueError(f"scene item {self.name!r}: transform must be a finite 4x4 matrix")
        object.__setattr__(self, "transform", t)


@dataclass(frozen=True)
class HeadCut:
    """Leave out the viewer's own head in a first-person view.

    Triangles of the items named in `items` that come within `radius` metres of `center`
    (scene coordinates, the eye) are not drawn (tested on each triangle's bounding sphere, so
    large triangles near the sphere go too). The default 0.2 m covers a head seen from the
    midpoint of its eyes; the camera's near plane (0.12 m) alone cannot, when the eye estimate
    lies deeper inside the head than that.
    """

    items: tuple
    center: tuple
    radius: float = 0.2

    def __post_init__(self):
        object.__setattr__(self, "items", tuple(self.items))
        c = np.asarray(self.center, dtype=float).reshape(-1)
        if c.shape != (3,) or not np.all(np.isfinite(c)) or not self.radius >= 0:
            raise ValueError(f"head cut needs a finite 3D centre and a radius >= 0, got {self.center}, {self.radius}")
        object.__setattr__(self, "center", tuple(c.tolist()))


@dataclass(frozen=True, eq=False)
class RenderedView:
    """One rendered image.

    Attributes
    ----------
    color : (h, w, 3) uint8
        sRGB-ish display colour (no gamma is applied by the Lambert path).
    depth : (h, w) float32, metres
        Distance along the view axis; 0 where nothing was drawn.
    camera : Camera
        The camera it was rendered from.
    """

    color: np.ndarray
    depth: np.ndarray
    camera: Camera


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) float32: area-weighted unit vertex normals (zero for unused vertices)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros((len(v), 3))
    idx = f.reshape(-1)
    for c in range(3):
        n[:, c] = np.bincount(idx, weights=np.repeat(fn[:, c], 3), minlength=len(v))
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(norm > 0, norm, 1.0)).astype(np.float32)


def _vertex_colors(mesh) -> np.ndarray | None:
    visual = getattr(mesh, "visual", None)
    if visual is None or getattr(visual, "kind", None) != "vertex":
        return None
    vc = np.asarray(visual.vertex_colors)
    if vc.shape != (len(mesh.vertices), 4):
        return None
    return vc.astype(np.float32) / 255.0


def _primitive_mesh(mesh, color):
    """A pyrender.Mesh with our own positions/normals/colours (faster than from_trimesh)."""
    import pyrender

    verts = np.ascontiguousarray(mesh.vertices, dtype=np.float32)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.uint32)
    normals = vertex_normals(verts, faces)
    colors = None if color is not None else _vertex_colors(mesh)
    base = np.array([1.0, 1.0, 1.0, 1.0] if colors is not None else [*(color or DEFAULT_COLOR), 1.0], dtype=float)
    material = pyrender.MetallicRoughnessMaterial(baseColorFactor=base, metallicFactor=0.0,
                                                 roughnessFactor=1.0, doubleSided=True)
    prim = pyrender.Primitive(positions=verts, normals=normals, indices=faces, color_0=colors,
                              material=material, mode=4)
    return pyrender.Mesh(primitives=[prim])


def checker_ground(*, center=(0.0, 0.0), extent: float = 8.0, tile: float = 0.5,
                   colors=((0.82, 0.82, 0.82), (0.66, 0.66, 0.66))):
    """A checker plane at z = 0: (vertices (n, 3) metres, faces (m, 3), colours (n, 4) float).

    The tiles are aligned with the world grid (a tile corner at the origin) so that it reads as
    a ruler of `tile` metres.
    """
    n = max(1, int(np.ceil(extent / tile)))
    i0 = int(np.floor(center[0] / tile)) - n // 2
    j0 = int(np.floor(center[1] / tile)) - n // 2
    ii, jj = np.meshgrid(np.arange(i0, i0 + n), np.arange(j0, j0 + n), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]])
    xy = (np.stack([ii, jj], axis=1)[:, None, :] + corners[None]) * tile
    verts = np.concatenate([xy, np.zeros((*xy.shape[:2], 1))], axis=2).reshape(-1, 3)
    base = (np.arange(len(ii)) * 4)[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    parity = ((ii + jj) % 2).astype(int)
    cols = np.asarray(colors, dtype=np.float32)[np.repeat(parity, 4)]
    cols = np.concatenate([cols, np.ones((len(cols), 1), np.float32)], axis=1)
    return verts.astype(np.float32), faces.astype(np.uint32), cols


class Renderer:
    """An off-screen renderer reused for a whole sequence; use it as a context manager.

    Parameters
    ----------
    width, height : int
        Image size, pixels.
    ground : bool
        Draw the checker ground plane at z = 0.
    ground_center : (2,) float, metres; ground_extent : float, metres
        Where the ground is and how large (a square).
    background : (3,) float in [0, 1]
    ambient : float
        Ambient light level (fraction of the base colour).
    key_light : float
        Intensity of the key directional light.
    key_direction : (3,) float
        Direction the key light travels (from the upper front-left by default).
    """

    def __init__(self, width: int = 640, height: int = 480, *, ground: bool = True,
                 ground_center=(0.0, 0.0), ground_extent: float = 8.0,
                 background=(1.0, 1.0, 1.0), ambient: float = 0.4, key_light: float = 0.7,
                 key_direction=(-0.4, 0.5, -1.0)):
        if int(width) < 1 or int(height) < 1 or int(width) > 8192 or int(height) > 8192:
            raise ValueError(f"image size {width}x{height} must be between 1x1 and 8192x8192 pixels")
        import pyrender

        self.width, self.height = int(width), int(height)
        self._scene = pyrender.Scene(bg_color=np.array([*background, 1.0]), ambient_light=np.full(3, float(ambient)))
        d = np.asarray(key_direction, dtype=float)
        light_pose = np.eye(4)
        light_pose[:3, :3] = _frame_along(-d / np.linalg.norm(d))
        self._scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=key_light), pose=light_pose)
        self._cam_node = self._scene.add(pyrender.PerspectiveCamera(yfov=np.radians(45.0)), pose=np.eye(4))
        self._nodes: dict[str, object] = {}
        self._ground = None
        if ground:
            v, f, c = checker_ground(center=ground_center, extent=ground_extent)
            mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=np.ones(4), metallicFactor=0.0,
                                                     roughnessFactor=1.0, doubleSided=True)
            normals = np.tile(np.array([[0, 0, 1]], np.float32), (len(v), 1))
            prim = pyrender.Primitive(positions=v, normals=normals, indices=f, color_0=c,
                                      material=mat, mode=4)
            self._ground = self._scene.add(pyrender.Mesh(primitives=[prim]), name="ground")
        self._r = osmesa.open_renderer(self.width, self.height)
        self._items: list[SceneItem] = []

    # -- lifetime ---------------------------------------------------------------------
    def close(self) -> None:
        """Release the OpenGL context (safe to call twice)."""
        if self._r is not None:
            self._r.delete()
            self._r = None

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- content ----------------------------------------------------------------------
    def set_frame(self, items: Sequence[SceneItem]) -> None:
        """Show exactly `items`: nodes of known names get the new mesh, others are removed.

        Each mesh is converted once here and uploaded on the next `render`, however many views
        are then rendered; the replaced meshes' buffers are freed then.
        """
        names = [it.name for it in items]
        if len(set(names)) != len(names):
            raise ValueError(f"scene items need unique names, got {names}")
        for name in list(self._nodes):
            if name not in names:
                self._scene.remove_node(self._nodes.pop(name))
        for it in items:
            color = it.color
            if color is None and _vertex_colors(it.mesh) is None:
                color = ACTOR_COLORS.get(it.name[:1], DEFAULT_COLOR)
            mesh = _primitive_mesh(it.mesh, color)
            node = self._nodes.get(it.name)
            if node is None:
                self._nodes[it.name] = self._scene.add(mesh, name=it.name, pose=it.transform)
            else:
                # out and back in: pyrender's scene indexes nodes by mesh, and a node whose mesh
                # was swapped in place could not be removed later (KeyError)
                self._scene.remove_node(node)
                node.mesh = mesh
                self._scene.add_node(node)
                self._scene.set_pose(node, it.transform)
        self._items = list(items)

    @property
    def items(self) -> list[SceneItem]:
        return list(self._items)

    # -- drawing ----------------------------------------------------------------------
    def _place_camera(self, camera: Camera) -> None:
        import pyrender

        cam = pyrender.PerspectiveCamera(yfov=np.radians(camera.yfov), znear=camera.znear,
                                         zfar=camera.zfar, aspectRatio=self.width / self.height)
        self._cam_node.camera = cam
        self._scene.set_pose(self._cam_node, camera.pose)

    def render(self, camera: Camera, *, hide: Sequence[str] = (), ground: bool = True,
               cut: HeadCut | None = None) -> RenderedView:
        """Draw the current frame from `camera`.

        `hide` names items left out of this view; `cut` leaves out the viewer's own head
        (the cut items are uploaded again without it, for this view only).
        """
        import pyrender

        if self._r is None:
            raise RuntimeError("this Renderer was closed; open a new one")
        self._place_camera(camera)
        hidden = [self._nodes[n] for n in hide if n in self._nodes]
        if not ground and self._ground is not None:
            hidden.append(self._ground)
        temporary = []
        if cut is not None and cut.radius > 0:
            for it in self._items:
                if it.name in cut.items and it.name not in hide:
                    hidden.append(self._nodes[it.name])
                    trimmed = _without_sphere(self._nodes[it.name].mesh, it.transform, cut)
                    if trimmed is not None:
                        temporary.append(self._scene.add(trimmed, pose=it.transform))
        for node in hidden:
            node.mesh.is_visible = False
        try:
            color, depth = self._r.render(self._scene, flags=pyrender.RenderFlags.SKIP_CULL_FACES)
        finally:
            for node in hidden:
                node.mesh.is_visible = True
            for node in temporary:
                self._scene.remove_node(node)
        return RenderedView(np.ascontiguousarray(color[..., :3]), depth.astype(np.float32), camera)

    def segmentation(self, camera: Camera, colors: dict[str, Sequence[int]] | None = None, *,
                     background: Sequence[int] = (0, 0, 0), cut: HeadCut | None = None) -> np.ndarray:
        """(h, w, 3) uint8: every item in one flat colour (no lighting, no ground).

        `colors` maps item names to RGB 0-255 (items not named are left out); by default item
        ``i`` gets red ``(i + 1) * 40``. `cut` as in `render`. Both sides of every triangle are drawn, as in `render`
        (pyrender's own segmentation pass culls back faces, which hides open meshes seen from
        inside). Silhouette pixels are antialiased, so they may hold blends of two colours.
        """
        import pyrender

        if self._r is None:
            raise RuntimeError("this Renderer was closed; open a new one")
        if colors is None:
            colors = {n: ((i + 1) * 40 % 256, 0, 0) for i, n in enumerate(self._nodes)}
        self._place_camera(camera)
        shown = [n for n in self._scene.mesh_nodes if n.mesh.is_visible]
        temporary = []
        for name, color in colors.items():
            node = self._nodes.get(name)
            if node is None:
                continue
            rgb = np.asarray(color, dtype=float).reshape(3) / 255.0
            material = pyrender.MetallicRoughnessMaterial(baseColorFactor=np.array([*rgb, 1.0]),
                                                         doubleSided=True)
            mesh = node.mesh
            if cut is not None and name in cut.items:
                mesh = _without_sphere(mesh, self._scene.get_pose(node), cut)
                if mesh is None:
                    continue
            prims = [pyrender.Primitive(positions=p.positions, indices=p.indices, material=material, mode=p.mode)
                     for p in mesh.primitives]
            temporary.append(self._scene.add(pyrender.Mesh(primitives=prims), pose=self._scene.get_pose(node)))
        bg = self._scene.bg_color.copy()
        for node in shown:
            node.mesh.is_visible = False
        try:
            self._scene.bg_color = np.array([*(np.asarray(background, float) / 255.0), 1.0])
            color, _ = self._r.render(self._scene, flags=pyrender.RenderFlags.FLAT | pyrender.RenderFlags.SKIP_CULL_FACES)
        finally:
            self._scene.bg_color = bg
            for node in temporary:
                self._scene.remove_node(node)
            for node in shown:
                node.mesh.is_visible = True
        return np.ascontiguousarray(color[..., :3])


def _without_sphere(mesh, transform: np.ndarray, cut: HeadCut):
    """pyrender.Mesh `mesh` without the triangles touching the cut sphere (None if empty)."""
    import pyrender

    inv = np.linalg.inv(transform)
    center = inv[:3, :3] @ np.asarray(cut.center) + inv[:3, 3]
    prims = []
    for p in mesh.primitives:
        faces = np.asarray(p.indices, dtype=np.int64).reshape(-1, 3)
        tri = np.asarray(p.positions, dtype=np.float64)[faces]
        mid = tri.mean(axis=1)
        reach = np.sqrt(((tri - mid[:, None]) ** 2).sum(axis=2).max(axis=1))
        # a triangle's bounding sphere meeting the cut sphere: conservative for large triangles
        keep = faces[np.linalg.norm(mid - center, axis=1) > cut.radius + reach]
        if len(keep):
            prims.append(pyrender.Primitive(positions=p.positions, normals=p.normals, color_0=p.color_0,
                                            indices=keep.astype(np.uint32), material=p.material, mode=4))
    return pyrender.Mesh(primitives=prims) if prims else None


def _frame_along(z: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose third column is `z` (pyrender lights shine along their -z)."""
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)
