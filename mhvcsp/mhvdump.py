"""Write the MHVs and labelled surfaces of one key segment, for users to look at (``mhvcsp mhv``).

Layout of the output folder, per actor ``X`` (``A``, ``B``) and part ``P`` (and ``whole``, the
union of the parts):

| file | what |
|---|---|
| ``X_P.npz`` | ``ijk (n,3) int32`` voxel indices (voxel ``(i,j,k)`` covers ``[i p, (i+1) p)``..., metres, z up, in that actor's capture coordinates), ``t_start``, ``t_end (n,) int32``, ``frames (n,w) uint64`` per-frame bit masks (bit ``t % 64`` of word ``t // 64``), ``classic (n,)`` Weinland MHV at ``T_end``, ``pitch``, ``tau``, ``root (3,)``, ``facing (2,)`` |
| ``X_P_surface.ply`` | the labelled boundary as a closed triangle mesh; face colours: start blue, end red, start+end purple, lateral grey |
| ``X_P_t_end.ply`` | the same mesh coloured by ``t_end / T_end`` (viridis) |
| ``summary.json`` | per volume: voxel count, volume (m^3), root, facing, label counts, voxels whose occupancy is not one interval |
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .volumes.mhv import MHV

__all__ = ["write_key_mhvs", "write_volume", "LABEL_COLOURS"]

LABEL_COLOURS = {1: (40, 90, 220), 2: (220, 50, 40), 3: (150, 60, 180), 4: (170, 170, 170)}
"""RGB per label bits: start, end, start+end, lateral."""


def write_volume(folder: Path, stem: str, mhv: MHV, frames_tol: int) -> dict:
    """Write one MHV as ``stem.npz``, ``stem_surface.ply`` and ``stem_t_end.ply`` into `folder`
    (the table above); returns its entry of ``summary.json``."""
    import matplotlib

    from .volumes.surface import labelled_surface

    np.savez_compressed(
        folder / f"{stem}.npz", ijk=mhv.ijk, t_start=mhv.t_start, t_end=mhv.t_end,
        frames=mhv.frames, classic=mhv.classic(), pitch=mhv.pitch, tau=mhv.tau,
        root=mhv.root, facing=mhv.facing)
    surf = labelled_surface(mhv, frames_tol=frames_tol)
    mesh = surf.mesh.copy()
    labels = surf.face_labels
    colours = np.array([LABEL_COLOURS.get(int(b), (0, 0, 0)) for b in range(8)], np.uint8)
    mesh.visual.face_colors = np.c_[colours[labels], np.full(len(labels), 255, np.uint8)]
    mesh.export(folder / f"{stem}_surface.ply")
    t_end = mhv.t_end[surf.face_voxel] / max(1, mhv.T_end)
    rgba = (matplotlib.colormaps["viridis"](t_end) * 255).astype(np.uint8)
    coloured = surf.mesh.copy()
    coloured.visual.face_colors = rgba
    coloured.export(folder / f"{stem}_t_end.ply")
    return {
        "voxels": len(mhv), "volume_m3": len(mhv) * mhv.pitch ** 3,
        "root": [float(v) for v in mhv.root], "facing": [float(v) for v in mhv.facing],
        "labels": {lab.value: n for lab, n in surf.counts().items()},
        "non_interval": mhv.non_interval,
    }


def write_key_mhvs(script, key: str, out, *, progress=None) -> Path:
    """Build the MHVs of key segment `key` of `script` and write them to `out` (atomically)."""
    from .io import atomic_output_dir, write_json
    from .plan import key_volumes, plan_edit

    plan = plan_edit(script)
    spec = plan.script.key(key)
    summary: dict = {"key": spec.name, "tau": None, "pitch": plan.pitch, "volumes": {}}
    with atomic_output_dir(out) as tmp:
        for actor in ("A", "B"):
            if progress:
                progress("mhv", 0 if actor == "A" else 1, 2)
            vol = key_volumes(plan, spec.index, actor)
            summary["tau"] = vol.tau
            for part, mhv in [*vol.parts.items(), ("whole", vol.whole)]:
                summary["volumes"][f"{actor}_{part}"] = write_volume(
                    tmp, f"{actor}_{part}", mhv, spec.tolerance.frames)
        write_json(tmp / "summary.json", summary)
    return Path(out).absolute()
