"""Exports of an edited interaction sequence: per-frame PLY meshes and a USD stage.

``meshes/A_0000.ply``, ``meshes/B_0000.ply``, ... hold each actor's mesh (the union of its
parts, vertex colours kept) at every timeline frame, already moved into the edited scene
(metres, z up); every actor of the result's transforms, so a scene's three or more too.
``scene.usdc`` (extra ``usd``) holds one ``Mesh`` prim per actor (``/Scene/A``, ``/Scene/B``,
...) with time-sampled points, topology and display colours, one time
sample per timeline frame at the capture's frame rate; usdview and Blender open it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from .errors import optional_import

__all__ = ["edited_mesh", "write_meshes", "write_usd"]


def edited_mesh(result, actor: str, t: int):
    """The mesh of `actor` at timeline frame `t`, moved into the edited scene (a copy)."""
    source = int(result.plan.timeline.source[actor][t])
    mesh = result.plan.actors[actor].mesh(source).copy()
    mesh.apply_transform(result.transforms[actor][t])
    return mesh


def write_meshes(result, folder, *, progress: Callable[[str, int, int], None] | None = None
                 ) -> list[Path]:
    """Write every edited frame of every actor (of ``result.transforms``: an `EditResult` or a
    `mhvcsp.scene.SceneResult`) as PLY into `folder`; return the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n = result.plan.timeline.n_frames
    paths = []
    for t in range(n):
        if progress:
            progress("meshes", t, n)
        for actor in result.transforms:
            path = folder / f"{actor}_{t:04d}.ply"
            edited_mesh(result, actor, t).export(path)
            paths.append(path)
    return paths


def write_usd(result, path, *, progress: Callable[[str, int, int], None] | None = None) -> Path:
    """Write the edited sequence as a USD stage (binary crate) at `path`."""
    optional_import("pxr", "usd")
    from pxr import Gf, Usd, UsdGeom, Vt

    path = Path(path)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    n = result.plan.timeline.n_frames
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(0, n - 1))
    stage.SetTimeCodesPerSecond(float(result.plan.script.fps))
    stage.SetFramesPerSecond(float(result.plan.script.fps))
    root = UsdGeom.Xform.Define(stage, "/Scene")
    stage.SetDefaultPrim(root.GetPrim())
    meshes = {a: UsdGeom.Mesh.Define(stage, f"/Scene/{a}") for a in result.transforms}
    colours = {a: meshes[a].CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex) for a in meshes}
    for t in range(n):
        if progress:
            progress("usd", t, n)
        for actor, prim in meshes.items():
            mesh = edited_mesh(result, actor, t)
            prim.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(mesh.vertices.astype(np.float32)), t)
            prim.GetFaceVertexCountsAttr().Set(
                Vt.IntArray.FromNumpy(np.full(len(mesh.faces), 3, dtype=np.int32)), t)
            prim.GetFaceVertexIndicesAttr().Set(
                Vt.IntArray.FromNumpy(mesh.faces.reshape(-1).astype(np.int32)), t)
            lo, hi = mesh.bounds
            prim.GetExtentAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*lo), Gf.Vec3f(*hi)]), t)
            vc = getattr(mesh.visual, "vertex_colors", None)
            if vc is not None and len(vc) == len(mesh.vertices):
                rgb = np.asarray(vc, dtype=np.float32)[:, :3] / 255.0
                colours[actor].Set(Vt.Vec3fArray.FromNumpy(rgb), t)
    for prim in meshes.values():
        prim.CreateSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
    stage.GetRootLayer().Save()
    return path
