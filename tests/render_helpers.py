"""Deterministic in-memory scenes for the render tests (primitives as two actors)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).with_name("golden")
FAILURES = Path(__file__).with_name("_failures")
SIZE = (160, 120)

# OSMesa (llvmpipe) output was bit-identical across processes here; the tolerances only absorb
# rounding differences of another Mesa/LLVM build: a pixel fails above 4/255 per channel, and up
# to 0.5% of pixels may fail (silhouette edges), none by more than 0.35.
TOLERANCE = dict(fail=4 / 255, failpercent=0.5, hardfail=0.35)

EYE_A = np.array([0.0, 0.0, 1.6])
GAZE_A = np.array([1.0, 0.0, 0.0])


def actor_a():
    """A capsule body (radius 0.22 m, top at 1.5 m) and a head sphere at its eye (1.6 m)."""
    import trimesh

    body = trimesh.creation.capsule(height=1.06, radius=0.22, count=[24, 24])
    body.apply_translation([0, 0, 0.22 + 0.53])
    head = trimesh.creation.icosphere(subdivisions=3, radius=0.11)
    head.apply_translation(EYE_A)
    return trimesh.util.concatenate([body, head])


def actor_b():
    """A box 0.4 x 0.3 x 1.7 m standing on the ground at its own origin, with vertex colours."""
    import trimesh

    box = trimesh.creation.box(extents=[0.4, 0.3, 1.7])
    box = box.subdivide().subdivide()
    box.apply_translation([0, 0, 0.85])
    t = (box.vertices[:, 2] / 1.7)[:, None]
    rgb = (np.array([40, 90, 220]) * (1 - t) + np.array([230, 230, 60]) * t).astype(np.uint8)
    box.visual.vertex_colors = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
    return box


def b_transform(x: float = 1.4, y: float = 0.2, phi_deg: float = 30.0) -> np.ndarray:
    c, s = np.cos(np.radians(phi_deg)), np.sin(np.radians(phi_deg))
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:2, 3] = [x, y]
    return m


def two_actor_items():
    from render.scene import SceneItem

    return [SceneItem("A", actor_a()), SceneItem("B", actor_b(), b_transform())]


def sweep_mhv():
    """A 5-voxel-thick wall sweeping along +x over 12 frames (2 cm voxels)."""
    from mhvcsp.volumes.mhv import MHV

    frames = []
    for t in range(12):
        ii, jj, kk = np.meshgrid(np.arange(t, t + 5), np.arange(0, 12), np.arange(0, 30), indexing="ij")
        frames.append(np.stack([ii.ravel(), jj.ravel(), kk.ravel()], axis=1))
    return MHV.from_frames(frames, pitch=0.02, facing=(1.0, 0.0), name="sweep")


def check_golden(request, name: str, image: np.ndarray, **tolerance):
    """Compare `image` with tests/golden/NAME.png; ``--update-golden`` rewrites it instead."""
    from render.compare import compare
    from render.images import write_image

    ref = GOLDEN / f"{name}.png"
    if request.config.getoption("--update-golden"):
        write_image(ref, image)
        return
    if not ref.is_file():
        FAILURES.mkdir(exist_ok=True)
        write_image(FAILURES / f"{name}_actual.png", image)
        raise AssertionError(f"golden image {ref} is missing; check {FAILURES / (name + '_actual.png')} "
                             "and create it with: pytest --update-golden")
    result = compare(image, ref, diff_dir=FAILURES, name=name, **{**TOLERANCE, **tolerance})
    assert result.passed, result.message
