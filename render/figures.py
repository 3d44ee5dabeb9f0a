"""The paper's figures as functions: MHVs by t_end (Fig. 3), labelled surfaces (Fig. 4), naive
composition beside the edited result (Fig. 7), first-person views (Fig. 8), contact sheets.

Each returns an (h, w, 3) uint8 image; `render.images.write_image` writes it.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from .camera import Camera
from .images import label, to_float, to_uint8
from .scene import HeadCut, Renderer, SceneItem

__all__ = [
    "LABEL_COLORS", "voxel_mesh", "mhv_t_end_mesh", "mhv_label_mesh", "mhv_camera",
    "render_mhv", "render_items", "naive_vs_edited", "first_person_pair", "side_by_side",
    "contact_sheet", "fit_camera",
]

# start blue, end red, lateral grey, start and end at once (did not move) purple
LABEL_COLORS = {1: (0.20, 0.40, 0.95), 2: (0.90, 0.20, 0.15), 3: (0.60, 0.25, 0.70), 4: (0.62, 0.62, 0.62)}


def voxel_mesh(surface, face_colors: np.ndarray):
    """The exposed voxel faces of a `mhvcsp.volumes.surface.LabelledSurface` as one trimesh.

    Vertices are not shared, so each triangle shows its own colour `face_colors` (F, 3) float
    in [0, 1], one row per triangle of ``surface.mesh``. Metres.
    """
    import trimesh

    m = surface.mesh
    faces = np.asarray(m.faces)
    cols = np.asarray(face_colors, dtype=float).reshape(len(faces), -1)[:, :3]
    verts = np.asarray(m.vertices)[faces.reshape(-1)]
    rgba = np.concatenate([to_uint8(np.repeat(cols, 3, axis=0)), np.full((len(verts), 1), 255, np.uint8)], axis=1)
    return trimesh.Trimesh(verts, np.arange(len(verts)).reshape(-1, 3), vertex_colors=rgba,
                           process=False, validate=False)


def mhv_t_end_mesh(mhv, *, cmap: str = "viridis", surface=None):
    """Fig. 3: the MHV's exposed voxel faces coloured by ``t_end / T_end`` (matplotlib `cmap`).

    `surface`: ``labelled_surface(mhv)`` of any ``e_t`` when already made (the faces do not
    depend on it; Fig. 4 of the same MHV then shares them).
    """
    import matplotlib

    from mhvcsp.volumes.surface import labelled_surface

    surface = surface if surface is not None else labelled_surface(mhv)
    t = np.asarray(surface.mesh.face_attributes["t_end"], dtype=float) / max(mhv.T_end, 1)
    return voxel_mesh(surface, matplotlib.colormaps[cmap](np.clip(t, 0, 1))[:, :3])


def mhv_label_mesh(mhv, *, frames_tol: int = 0, colors: Mapping[int, Sequence[float]] = LABEL_COLORS,
                   surface=None):
    """Fig. 4: the labelled boundary, start blue, end red, lateral grey (start+end purple).

    Labels follow METHOD.md section 3 with time tolerance `frames_tol` (``e_t``, frames);
    `surface`: ``labelled_surface(mhv, frames_tol=frames_tol)`` when already made.
    """
    from mhvcsp.volumes.surface import labelled_surface

    if surface is None or surface.frames_tol != int(frames_tol):
        surface = labelled_surface(mhv, frames_tol=int(frames_tol))
    bits = np.asarray(surface.face_labels, dtype=int)
    table = np.array([colors.get(b, (0.0, 0.0, 0.0)) for b in range(8)], dtype=float)
    return voxel_mesh(surface, table[bits])


def fit_camera(lo: np.ndarray, hi: np.ndarray, *, direction: Sequence[float], yfov: float = 35.0,
               aspect: float = 4 / 3, margin: float = 1.15, name: str = "") -> Camera:
    """A camera looking at the box ``[lo, hi]`` (metres) from `direction`, framing all of it."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    center = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    half = math.radians(yfov) / 2
    half = min(half, math.atan(math.tan(half) * aspect))
    dist = margin * radius / math.sin(half)
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    return Camera(center + dist * d, center, yfov=yfov, znear=max(0.01, dist - 2 * radius),
                  zfar=dist + 4 * radius, name=name)


def mhv_camera(mhv, *, azimuth: float = 50.0, elevation: float = 25.0, yfov: float = 35.0,
               aspect: float = 4 / 3) -> Camera:
    """A 3/4 view of `mhv`: `azimuth` degrees to the left of its facing, `elevation` up."""
    lo = mhv.bounds[0] * mhv.pitch
    hi = (mhv.bounds[1] + 1) * mhv.pitch
    f = np.asarray(mhv.facing, float)
    a = math.atan2(f[1], f[0]) + math.radians(azimuth)
    e = math.radians(elevation)
    d = (math.cos(a) * math.cos(e), math.sin(a) * math.cos(e), math.sin(e))
    return fit_camera(lo, hi, direction=d, yfov=yfov, aspect=aspect, name=f"mhv {mhv.name}")


def render_items(items: Sequence[SceneItem], camera: Camera, *, size=(640, 480), ground: bool = True,
                 renderer: Renderer | None = None, cut: HeadCut | None = None) -> np.ndarray:
    """(h, w, 3) uint8: one frame of `items` from `camera` (a fresh renderer unless given one)."""
    if renderer is not None:
        renderer.set_frame(items)
        return renderer.render(camera, ground=ground, cut=cut).color
    with Renderer(*size, ground=ground, ground_center=camera.target[:2]) as r:
        r.set_frame(items)
        return r.render(camera, ground=ground, cut=cut).color


def render_mhv(mhv, *, color_by: str = "t_end", size=(640, 480), camera: Camera | None = None,
               frames_tol: int = 0, cmap: str = "viridis", title: str | None = None,
               renderer: Renderer | None = None, surface=None) -> np.ndarray:
    """Fig. 3 (``color_by="t_end"``) or Fig. 4 (``color_by="labels"``) of one MHV, titled
    (drawn by `renderer`, of `size`, when given; a fresh one otherwise). `surface`:
    ``labelled_surface(mhv, frames_tol=frames_tol)`` when already made (both figures use it)."""
    if color_by == "t_end":
        mesh = mhv_t_end_mesh(mhv, cmap=cmap, surface=surface)
        default = f"{mhv.name}: t_end / T_end ({cmap}, T_end = {mhv.T_end})"
    elif color_by == "labels":
        mesh = mhv_label_mesh(mhv, frames_tol=frames_tol, surface=surface)
        default = f"{mhv.name}: start blue, end red, lateral grey (e_t = {frames_tol})"
    else:
        raise ValueError(f"color_by must be 't_end' or 'labels', got {color_by!r}")
    cam = camera or mhv_camera(mhv, aspect=size[0] / size[1])
    img = render_items([SceneItem("mhv", mesh)], cam, size=size, ground=False, renderer=renderer)
    return label(img, title if title is not None else default, size=max(10, size[1] // 32))


def side_by_side(images: Sequence[np.ndarray], titles: Sequence[str] | None = None, *,
                 gap: int = 4) -> np.ndarray:
    """(h, sum w + gaps, 3) uint8: images of equal height in a row, each titled."""
    imgs = [to_uint8(np.asarray(i))[..., :3] for i in images]
    if not imgs or len({i.shape[0] for i in imgs}) != 1:
        raise ValueError("side_by_side needs at least one image and all of the same height")
    if titles is not None:
        imgs = [label(i, t, size=max(10, i.shape[0] // 24)) for i, t in zip(imgs, titles)]
    h = imgs[0].shape[0]
    sep = np.full((h, gap, 3), 255, np.uint8)
    row = [imgs[0]]
    for i in imgs[1:]:
        row += [sep, i]
    return np.concatenate(row, axis=1)


def naive_vs_edited(naive: Sequence[SceneItem], edited: Sequence[SceneItem], camera: Camera, *,
                    size=(640, 480), renderer: Renderer | None = None,
                    titles=("naive composition", "edited")) -> np.ndarray:
    """Fig. 7: both captures with identity transforms beside the edited result, same camera."""
    left = render_items(naive, camera, size=size, renderer=renderer)
    right = render_items(edited, camera, size=size, renderer=renderer)
    return side_by_side([left, right], titles)


def first_person_pair(items: Sequence[SceneItem], cameras: Mapping[str, Camera], *, size=(640, 480),
                      renderer: Renderer | None = None,
                      cuts: Mapping[str, HeadCut] | None = None) -> np.ndarray:
    """Fig. 8: the first-person view of each actor (`cameras` name -> camera), side by side.

    `cuts` (name -> `HeadCut`) leaves each viewer's own head out of its view.
    """
    imgs, titles = [], []
    for name, cam in cameras.items():
        cut = (cuts or {}).get(name)
        imgs.append(render_items(items, cam, size=size, renderer=renderer, cut=cut))
        titles.append(f"seen by {name}")
    return side_by_side(imgs, titles)


def contact_sheet(images: Sequence[np.ndarray], labels: Sequence[str] | None = None, *,
                  columns: int = 8, thumb_width: int = 160) -> np.ndarray:
    """A grid of thumbnails `thumb_width` pixels wide, each labelled (e.g. its frame number).
    Thumbnails are area averages (OpenImageIO's box filter: 15x faster than its default
    Lanczos, mean difference 0.7/255 on renders)."""
    import OpenImageIO as oiio

    if not images:
        raise ValueError("a contact sheet needs at least one image")
    h0, w0 = np.asarray(images[0]).shape[:2]
    tw = int(thumb_width)
    th = max(1, round(h0 * tw / w0))
    thumbs = []
    for k, img in enumerate(images):
        src = oiio.ImageBuf(np.ascontiguousarray(to_float(np.asarray(img)[..., :3])))
        dst = oiio.ImageBufAlgo.resize(src, filtername="box", roi=oiio.ROI(0, tw, 0, th, 0, 1, 0, 3))
        t = to_uint8(dst.get_pixels(oiio.FLOAT).reshape(th, tw, 3))
        if labels is not None:
            t = label(t, str(labels[k]), size=max(9, th // 9))
        thumbs.append(t)
    cols = max(1, min(int(columns), len(thumbs)))
    rows = math.ceil(len(thumbs) / cols)
    gap = 2
    sheet = np.full((rows * (th + gap) + gap, cols * (tw + gap) + gap, 3), 255, np.uint8)
    for k, t in enumerate(thumbs):
        r, c = divmod(k, cols)
        y, x = gap + r * (th + gap), gap + c * (tw + gap)
        sheet[y:y + th, x:x + tw] = t
    return sheet
