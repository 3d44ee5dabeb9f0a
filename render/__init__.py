"""Headless rendering of edited interaction scenes: pyrender on OSMesa, OpenImageIO images.

Importing `render` is cheap and imports no OpenGL; `render.osmesa` chooses OSMesa
(``PYOPENGL_PLATFORM=osmesa``) before pyrender is first imported, inside the functions that draw.
The engine (`mhvcsp`) never imports this package; only `mhvcsp.cli` does, lazily.

Modules
-------
camera    `Camera`, `look_at`, `orbit`, `load_camera_path` (CSV/JSON), `first_person`
scene     `SceneItem`, `HeadCut`, `Renderer` (one OSMesa context per sequence, a context manager)
figures   the paper's figures: `render_mhv` (Fig. 3 by t_end, Fig. 4 labels), `naive_vs_edited`
          (Fig. 7), `first_person_pair` (Fig. 8), `contact_sheet`
images    `write_image` (PNG 8-bit, EXR half colour + float depth, metadata), `read_image`,
          `VideoWriter`/`write_video` (MP4, H.264)
compare   `compare` -> `Comparison` (fail / failpercent / hardfail rule, PSNR, diff images)
run       `load_run`, `RunScene`, `render_run`: the views of a finished ``mhvcsp edit`` run

Camera path files (`load_camera_path`)
--------------------------------------
CSV with header ``eye_x,eye_y,eye_z,target_x,target_y,target_z`` and optional ``frame``,
``yfov`` (degrees), ``up_x,up_y,up_z``; or JSON ``{"cameras": [{"eye": [x, y, z],
"target": [x, y, z], "up": [0, 0, 1], "yfov": 45}, ...]}``. One camera per frame, metres, z up,
in the edited scene.

Output layout of ``mhvcsp render DIR`` (`render_run`), all under ``DIR/renders/``
--------------------------------------------------------------------------------
orbit/frame_TTTT.png, .exr      free viewpoint circling the scene once over the frames; the EXR
                                holds R, G, B (half) and Z (float, metres along the view axis)
first-person/A_TTTT.png, B_...  each actor's view from its eye along its gaze (70 degree field
                                of view, near plane 0.12 m, own head left out within 0.2 m)
figures/fig3_mhv_t_end_KEY_A.png   MHV of actor A over key segment KEY coloured by t_end/T_end
figures/fig4_labels_KEY_A.png      its labelled surface: start blue, end red, lateral grey,
                                   start and end at once purple (e_t = the key's tolerance)
figures/fig7_naive_vs_edited_KEY.png  both captures untransformed beside the edited result, at
                                   the last frame of the key segment; the ray contact points
                                   of result.json metrics.key[].contact in yellow
figures/fig8_first_person_KEY.png  both first-person views at that frame
sheet/orbit.png                 contact sheet of the orbit view, labelled with frame numbers
                                (at most 64 thumbnails: longer sequences are sampled evenly)
video/orbit.mp4, video/first-person_A.mp4, ...   the sequences as H.264 at the script's fps
path/frame_TTTT.png             with ``render_run(camera_path=FILE)``: one camera per frame
index.json                      the files written by the last call, by view

``TTTT`` is the timeline frame. Every image carries metadata attributes ``mhvcsp:frame``,
``mhvcsp:source_A``, ``mhvcsp:source_B``, ``mhvcsp:view``, ``mhvcsp:actor`` (first-person),
``mhvcsp:camera_pose`` (16 numbers, camera-to-world, row-major). Rendering only some views keeps
the other views' folders of an earlier call; the folder is replaced atomically.

Shading is deterministic: per-vertex two-sided Lambert (ambient 0.4 and one key directional
light), vertex colours of the input meshes or a flat colour per actor (A orange, B blue), a
checker ground plane of 0.5 m tiles at z = 0. OSMesa output is bit-identical between runs here.
"""
from __future__ import annotations

import importlib

__all__ = ["camera", "scene", "figures", "images", "compare", "run"]


def __getattr__(name: str):
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module 'render' has no attribute {name!r}")
