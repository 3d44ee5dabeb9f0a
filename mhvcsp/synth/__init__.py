"""A synthetic, separately captured two-actor sword fight with its edit script and ground truth.

Two humanoids (`mhvcsp.synth.humanoid`: A 1.82 m, B 1.68 m, different girths and colours; parts
``body``, ``sword`` and ``glove``) perform one choreographed fight *together* in one world at
25 fps. Each actor is then written *as if captured alone*: in its own capture coordinates, at
its own tempo per segment, as frame-wise unstructured meshes. The edit script pairs the key
segments, and the ground truth says where the editor should put B.

In memory: `make_choreography(size, seed)` returns the joint scene (`Choreography`): per true
frame and actor the skeleton `BodyPose`, the segments (`MotionSegment`), tempos and capture
transforms; its methods give capsules, normalised frames and head poses. `frame_meshes` and
`head_track` give what each capture shows, `ground_truth` the truth. `check_key` is a slow,
obvious evaluation of every interaction and fidelity condition of a key segment on the signed
distance field, which the tests use to prove the data right.
On disk: `write_synthetic(out, size=..., seed=...)` (command ``mhvcsp synth``).
Three actors (``mhvcsp synth --actors 3``, `write_synthetic(..., actors=3)`): `mhvcsp.synth.group`,
A, B and a third actor C meeting pair by pair with the same key designs, the ground truth an
edit per actor.

Modules: `humanoid` (the capsule body and its pose), `design` (the key segments, the plans of
the sizes, the script's grid), `choreography` (the joint scene), `capture` (frame meshes and
head tracks in the file axes), `truth` (the ground truth and `check_key`), `write` (the files).

The fight (key segments, in order; ``demo`` has the first four marked *)
-------------------------------------------------------------------------
============== ================= ======================= ==========================================
name           type              parts (A, B)            what happens
============== ================= ======================= ==========================================
attack-guard*  end&end           sword, sword            A slashes down, B raises a horizontal
                                                         guard; the blades meet only at the end
bind           lateral&lateral   sword, sword            blades crossed, both side-step together
               always                                    (paper only)
after-guard*   start&start       sword, sword            the blades start together and part
dodge*         lateral&lateral   sword, body             A thrusts at head height through where B's
               never                                     head was, after B stepped back (demo:
                                                         from a less folded arm)
punch*         end&lateral       glove, body             A's glove ends on B's chest while B
                                                         moves sideways into it (demo: B is
                                                         in place; both lower their swords)
after-punch    start&lateral     glove, body             the glove starts on B and withdraws, B
                                                         moves on sideways (paper only)
push           end&start         glove, body             A's glove reaches B's still chest at the
                                                         end; B raises its arms (paper only)
push-back      start&end         body, glove             the same with roles swapped (paper only)
counter        end&end           sword, sword            attack-guard with B attacking (paper)
============== ================= ======================= ==========================================

Every contact is designed with margin: motions towards a contact accelerate into it and then
hold the contact pose for the last ~20 % of the segment (the temporal normalisation of
METHOD.md section 1 may drop the last frames of the longer actor), motions leaving a contact
start at full speed, and the fidelity pairs (bodies, swords against bodies) keep more than
one voxel apart in every key frame. Between key segments the actors walk (a curved path with a
gait) and turn to the next place of the fight; within a linked group (attack-guard, bind,
after-guard; punch, after-punch) three held frames separate the key segments.

Files written by `write_synthetic`
----------------------------------
``A/body_0000.ply``, ``A/sword_0000.ply``, ``A/glove_0000.ply``, ... (and ``B/...``)
    binary little-endian PLY per part and capture frame: float32 vertices in millimetres,
    y up (file ``(x, y, z) = 1000 * (x, z, -y)`` of the capture coordinates, z up), uint8
    vertex colours, triangle faces. Marching cubes of the signed distance field on a grid
    with a random sub-voxel offset per frame, so vertex counts and topology change every
    frame. A few transitional frames have small holes punched in the back.
``A/head.csv``, ``B/head.csv``
    ``frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z`` (FORMATS.md): eye = midpoint of the eyes
    in mm, gaze = unit head-forward direction, both in the file axes.
``edit.toml``
    the edit script (FORMATS.md), key ranges in each actor's own frame numbers.
``ground_truth.json``
    ``generator``: ``{"size", "seed", "version"}``.
    ``fps``, ``voxel`` (metres, the script's pitch used for the roots).
    ``key``: list in script order, each with ``name``, ``type``, ``x``, ``y`` (metres),
    ``phi`` (degrees in [0, 360)), ``L`` (metres), ``theta_A``, ``theta_B`` (degrees in
    (-180, 180]) in the pose convention of FORMATS.md; ``grid_pose``: the same rounded to the
    search grid (``x - C^A_x`` a multiple of ``step_xy``, ``phi`` of ``step_deg``);
    ``root_A``, ``root_B`` (3,): MHV roots in A's and in B's capture coordinates (metres,
    z up); ``facing_A``, ``facing_B`` (2,): mean facings in the same coordinates; ``A``,
    ``B``: capture frame ranges ``[start, stop)``; ``tau``: normalised length; ``true``:
    the true frame range.
    ``segments``: every segment in order with ``kind`` (key or transitional), ``name``,
    ``true`` ``[start, stop)``, ``A`` and ``B`` capture ranges, ``tempo`` (capture length /
    true length per actor) and ``timeline`` ``[start, stop)`` after normalisation.
    ``frames``: ``{"true", "timeline", "A", "B"}`` frame counts.
    ``correspondence``: ``{"A": [...], "B": [...]}``, for each true frame the capture frame
    showing the nearest instant; ``source_time``: for each capture frame its true time
    (fractional true frames).
    ``capture``: per actor ``yaw_deg``, ``offset`` (metres) and ``matrix`` (4x4), the rigid
    map world -> capture coordinates (metres, z up), and ``height``.
    ``relative``: ``matrix`` (4x4) B capture -> A capture and ``phi`` (degrees): the one rigid
    edit that restores the true scene for every key segment.

The true placement holds for every key: B's root ``C^B`` (in B's capture) mapped by
``relative`` is ``(x, y)`` and ``phi`` is its rotation, so ``q' = R(phi) (q - C^B) + (x, y,
C^B_z)`` (docs/internals.md) is exactly ``relative`` applied to ``q``.
"""
from __future__ import annotations

from __future__ import annotations

from .capture import frame_meshes, head_track
from .choreography import Choreography, MotionSegment, make_choreography
from .design import KEYS, PLANS, SIZES, KeyDesign
from .group import GROUP_PLANS, group_edit_toml, group_truth, make_group_choreography
from .humanoid import PARTS, BodyPose, Build
from .truth import KeyCheck, check_key, grid_pose, ground_truth, segment_voxels
from .write import edit_toml, write_ply, write_synthetic

__all__ = [
    "Build",
    "BodyPose",
    "PARTS",
    "KeyDesign",
    "KEYS",
    "PLANS",
    "SIZES",
    "MotionSegment",
    "Choreography",
    "make_choreography",
    "frame_meshes",
    "head_track",
    "segment_voxels",
    "grid_pose",
    "ground_truth",
    "KeyCheck",
    "check_key",
    "edit_toml",
    "write_ply",
    "write_synthetic",
    "GROUP_PLANS",
    "make_group_choreography",
    "group_edit_toml",
    "group_truth",
]
