"""The edit script (FORMATS.md "Edit script"): parse, validate completely, fill every default.

A script is read with `tomllib` and checked in full before any work starts; the result is a
frozen `EditScript` of nested frozen dataclasses in which every optional value has its default.
A script is data only: nothing in it is ever executed or evaluated (frame patterns accept one
``{frame}`` field with an integer format spec and nothing else).

Every problem raises a `ScriptError` whose message is one sentence naming the script, the key
path (``grid.voxel``, ``key[2].type``, ``actors.B.parts.sword``) and the fix, with the closest
valid name for a misspelt key or value.

Defaults
--------
========================  ==========================================================
``fps``                   25.0 (frames per second of both captures)
``units`` / ``up``        ``"m"`` / ``"z"``
``grid``                  ``voxel = 0.010``, ``step_xy = 0.010`` (metres), ``step_deg = 2.0``,
                          ``refine``: on for a pair, off in a scene of more actors (sub-grid
                          refinement after the choice, METHOD.md 7; not yet in a scene)
``actors.X.gaze``         ``[1, 0, 0]`` in input axes (used only without ``head``)
``actors.X.eye_height``   1.6 m expressed in the input ``units`` (used only without ``head``)
``key[i].name``           ``"key<i>"``
``key[i].mode``           none: required for ``lateral&lateral`` (the three modes mean opposite
                          things, so the script must say which); beside another type it is
                          ignored with a `ScriptWarning` (FORMATS.md's example does that)
``key[i].parts``          ``["*", "*"]``: the whole actors (``"*"`` is stored as ``None``)
``key[i].forbid``         ``[["body", "body"]]``; ``[]`` switches fidelity off
``key[i].visibility``     absent = no visibility constraint; when given, ``half_angle = 30``
                          degrees, ``range`` none (metres), ``occlusion = false``, ``frames``
                          none = the whole key segment; ``frames = [a, b]`` counts frames of the
                          *normalised* key segment, end exclusive, ``0 <= a < b <= tau``
``key[i].tolerance``      ``frames = 0`` (e_t), ``contact`` = one voxel (e_c, metres)
``key[i].bounds``         each of ``L`` (metres), ``theta_A``, ``theta_B`` (degrees) optional
``key[i].shift``          none; ``[lo, hi]`` integer frames, ``lo <= 0 <= hi``: B's range may
                          slide by every ``dt`` in ``lo..hi`` (B's shifted ranges must stay in
                          B's capture and keep the key order, checked with the capture)
``path``                  ``delta = 0.5``, ``lambda = 1.0``, ``alpha = 20.0``, ``v_k = 0.02``
                          (metres per frame), ``r_k = 0.02`` (facing change per frame),
                          ``clearance = 0.02``, ``collisions = true``, ``stretch = 1`` (in
                          [1, 8]: how far a transitional segment may be re-timed where moving
                          the roots cannot keep the bodies apart; 1 never re-times)
========================  ==========================================================

Motion-capture actors
---------------------
``[actors.X] bvh = "file.bvh"`` gives an actor by a BVH clip instead of mesh frames
(`mhvcsp.inputs.bvh`): its ``body`` is made of capsules around the bones, ``props`` add parts held by
joints, and the head track comes from the head joint. ``frames``, ``parts``, ``head``, ``gaze``
and ``eye_height`` cannot be given with it. Optional keys (defaults in brackets):

========================  ==========================================================
``bvh_units``             the file's unit: ``"m"``, ``"cm"``, ``"mm"``, ``"in"``/``"inches"``
                          or ``"cmu"`` (inches / 0.45, the CMU database) [guessed from the
                          skeleton's height, with a warning]
``bvh_scale``             instead of ``bvh_units``: metres per file unit
``bvh_up``                up axis of the file [``"y"``, the BVH convention]
``start`` / ``stop``      rows of the BVH file used, end exclusive [0 / the last row]
``mirror``                mirror left and right [false]
``delay``                 frames at the script's fps the first pose is held [0]
``radius``                limb capsule radius, metres; torso, head, hands, fingers scaled [0.05]
``remesh``                re-mesh every frame (smooth union, marching cubes) [false]
``props``                 ``{ sword = { joint = "RightHand", length = 0.9, offset = [x, y, z],
                          axis = [x, y, z], radius = 0.016 } }``: offset (metres) and axis in
                          the joint's local BVH axes; axis [along the joint's bone]
``gaze_axis``             the head's forward axis in the head joint's local axes [[0, 0, 1]]
``head_joint``            [``"Head"``]
========================  ==========================================================

The clip is resampled to the script's ``fps``; key ranges count its frames at that rate.

Relative paths must stay inside the script's folder; this is checked on the normalised path
(``..`` may not climb out), so symlinks inside the folder may point anywhere. An absolute
path is accepted with a `ScriptWarning`. Frame numbers (key ranges, ``visibility.frames`` aside) count the frames of each capture from 0
at its first frame file, end exclusive.
"""
from __future__ import annotations

import math
import os
import re
import string
import tomllib
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

from ..errors import InputNotFoundError, ScriptError, SegmentError, suggest

__all__ = [
    "EditScript", "GridOptions", "ActorSpec", "BvhSpec", "PropSpec", "KeySpec", "VisibilitySpec", "ToleranceSpec",
    "BoundsSpec", "PathOptions", "KeyRangeError", "ScriptWarning", "INTERACTION_TYPES",
    "LATERAL_MODES", "UNITS", "UP_AXES", "load_script", "parse_script", "check_inputs",
]

UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
UP_AXES = ("z", "y")
ACTOR_NAMES = ("A", "B")   # the two actors of a classic script, and a key's default `between`
INTERACTION_TYPES = (
    "end&start", "start&end", "end&end", "start&start", "end&lateral", "lateral&end",
    "start&lateral", "lateral&start", "lateral&lateral",
)
LATERAL_MODES = ("always", "sometimes", "never")
WHOLE = "*"
DEFAULT_EYE_HEIGHT_M = 1.6

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")
_ACTOR_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_PART_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")
_TOP_KEYS = ("fps", "units", "up", "grid", "anchor", "actors", "key", "path")
_GRID_KEYS = ("voxel", "step_xy", "step_deg", "refine")
_ACTOR_KEYS = ("frames", "parts", "head", "gaze", "eye_height", "bvh", "bvh_units",
               "bvh_scale", "bvh_up", "start", "stop", "mirror", "delay", "radius", "remesh",
               "props", "gaze_axis", "head_joint")
_BVH_ONLY = ("bvh_units", "bvh_scale", "bvh_up", "start", "stop", "mirror", "delay", "radius",
             "remesh", "props", "gaze_axis", "head_joint")
_PROP_KEYS = ("joint", "length", "offset", "axis", "radius")
BVH_UNIT_NAMES = ("m", "cm", "mm", "in", "inch", "inches", "cmu")
_KEY_FIELDS = ("name", "between", "type", "mode", "parts", "forbid", "visibility", "tolerance",
               "bounds", "shift", "watch")
_VIS_KEYS = ("half_angle", "range", "occlusion", "frames")
_TOL_KEYS = ("frames", "contact")
_BOUNDS_KEYS = ("L", "theta_A", "theta_B")
_PATH_KEYS = ("delta", "lambda", "alpha", "v_k", "r_k", "clearance", "collisions", "stretch")


class KeyRangeError(ScriptError, SegmentError):
    """A key segment range is reversed, empty, overlapping or beyond the capture."""


class ScriptWarning(UserWarning):
    """Something in the edit script is allowed but probably not meant (e.g. an absolute path)."""


# ---------------------------------------------------------------------------------------
# the frozen values
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GridOptions:
    """Voxel pitch and placement grid: `voxel`, `step_xy` in metres, `step_deg` in degrees;
    `refine`: search each key again on a grid four times finer near its equally good poses
    (METHOD.md section 7); None (not given) means on for a pair and off in a scene of more
    actors (not yet supported there; an explicit true is refused in a scene)."""

    voxel: float = 0.010
    step_xy: float = 0.010
    step_deg: float = 2.0
    refine: bool | None = None


@dataclass(frozen=True)
class PropSpec:
    """A prop of a BVH actor: a capsule held by `joint` (see `mhvcsp.inputs.bvh.Prop`).

    `length` and `radius` in metres; `offset` (metres) and `axis` in the joint's local BVH
    axes; `axis` None = along the joint's bone.
    """

    joint: str
    length: float
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] | None = None
    radius: float = 0.016


@dataclass(frozen=True)
class BvhSpec:
    """A motion-capture actor (``bvh = "file.bvh"``); see `mhvcsp.inputs.bvh.bvh_actor`.

    Attributes
    ----------
    path : str
        Absolute path of the BVH file.
    units : str or None
        ``bvh_units`` as written (None when `scale` was given or units are guessed).
    scale : float or None
        Metres per file unit; None = guessed from the skeleton's height (with a warning).
    up : str
        Up axis of the file, ``"y"`` (BVH convention) or ``"z"``.
    start, stop : int, int or None
        Rows of the file used (BVH file frames, end exclusive; None = to the end).
    mirror : bool
    delay : int
        Frames (at the script's fps) the first pose is held before the motion starts.
    radius : float
        Limb capsule radius, metres (torso, head, hands, fingers scaled from it).
    remesh : bool
    props : dict[str, PropSpec]
    gaze_axis : (3,) tuple of float
        The head's forward axis in the head joint's local BVH axes.
    head_joint : str
    """

    path: str
    units: str | None = None
    scale: float | None = None
    up: str = "y"
    start: int = 0
    stop: int | None = None
    mirror: bool = False
    delay: int = 0
    radius: float = 0.05
    remesh: bool = False
    props: dict[str, PropSpec] = field(default_factory=dict)
    gaze_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    head_joint: str = "Head"


@dataclass(frozen=True)
class ActorSpec:
    """One actor's inputs as the script names them, paths absolute.

    Attributes
    ----------
    name : str
        ``"A"`` or ``"B"``.
    parts : dict[str, str]
        Frame source of every part, ``"body"`` first (from ``frames``): an absolute frame
        pattern with a ``{frame}`` field, or an absolute folder of frame files.
    head : str or None
        Absolute path of the head-track CSV.
    gaze : (3,) tuple of float
        Fallback gaze in the *input* axes (not normalised).
    eye_height : float
        Fallback eye height in the *input* units.
    bvh : BvhSpec or None
        Set for a motion-capture actor; its `parts` then map ``"body"`` and every prop to the
        BVH file (the meshes are generated, see `mhvcsp.inputs.bvh`) and `head` is None.
    """

    name: str
    parts: dict[str, str]
    head: str | None = None
    gaze: tuple[float, float, float] = (1.0, 0.0, 0.0)
    eye_height: float = DEFAULT_EYE_HEIGHT_M
    bvh: BvhSpec | None = None

    @property
    def frames(self) -> str:
        """The frame source of the part ``"body"``."""
        return self.parts["body"]


@dataclass(frozen=True)
class VisibilitySpec:
    """Mutual visibility (METHOD.md section 5): degrees, metres, normalised key frames."""

    half_angle: float = 30.0
    range: float | None = None
    occlusion: bool = False
    frames: tuple[int, int] | None = None


@dataclass(frozen=True)
class ToleranceSpec:
    """`frames` = e_t (frames, >= 0); `contact` = e_c (metres, >= 0; default one voxel)."""

    frames: int = 0
    contact: float = 0.010


@dataclass(frozen=True)
class BoundsSpec:
    """Optional ``[lo, hi]`` limits on `L` (metres), `theta_A`, `theta_B` (degrees)."""

    L: tuple[float, float] | None = None
    theta_A: tuple[float, float] | None = None
    theta_B: tuple[float, float] | None = None

    def __bool__(self) -> bool:
        return any(v is not None for v in (self.L, self.theta_A, self.theta_B))


@dataclass(frozen=True)
class KeySpec:
    """One key segment pair.

    The key's two actors are `between`; the search places the second relative to the first, so
    everything named "A" / "B" below (ranges, parts, forbid, ``theta_A`` / ``theta_B``) means the
    first / the second actor of `between` (for the default ``("A", "B")`` that is actors A and B).

    Attributes
    ----------
    index : int
        Position in the script, from 0.
    name : str
        Unique, usable as a file name.
    A, B : (start, stop) tuple of int
        Frames of the captures of ``between[0]`` and ``between[1]``, end exclusive.
    type : str
        One of `INTERACTION_TYPES`.
    mode : str or None
        One of `LATERAL_MODES` for ``lateral&lateral``, else None.
    parts : (str or None, str or None)
        Interest volumes of A and of B; None = the whole actor.
    forbid : tuple of (str or None, str or None)
        Fidelity pairs (A part, B part); None = the whole actor.
    visibility : VisibilitySpec or None
    tolerance : ToleranceSpec
    bounds : BoundsSpec
    shift : (lo, hi) tuple of int or None
        Frames B's range may slide by (``lo <= 0 <= hi``); None: B's range as given.
    between : (str, str)
        The names of the key's two actors, first the one the second is placed against.
    watch : tuple of str
        Other actors whose view cones must hold the key's two actors (``watch = ["C"]``: the
        referee watches), checked on the chosen placement (`mhvcsp.scene.watch_report`).
    """

    index: int
    name: str
    A: tuple[int, int]
    B: tuple[int, int]
    type: str
    mode: str | None = None
    parts: tuple[str | None, str | None] = (None, None)
    forbid: tuple[tuple[str | None, str | None], ...] = (("body", "body"),)
    visibility: VisibilitySpec | None = None
    tolerance: ToleranceSpec = field(default_factory=ToleranceSpec)
    bounds: BoundsSpec = field(default_factory=BoundsSpec)
    shift: tuple[int, int] | None = None
    between: tuple[str, str] = ACTOR_NAMES
    watch: tuple[str, ...] = ()

    def range(self, actor: str) -> tuple[int, int]:
        """The ``(start, stop)`` range of the actor named `actor` (one of `between`)."""
        if actor == self.between[0]:
            return self.A
        if actor == self.between[1]:
            return self.B
        raise KeyError(f"key {self.name!r} is between {self.between[0]} and {self.between[1]}, "
                       f"not {actor}")

    @property
    def tau(self) -> int:
        """Length of the normalised key segment, ``min(len A, len B)``."""
        return min(self.A[1] - self.A[0], self.B[1] - self.B[0])


@dataclass(frozen=True, kw_only=True)
class PathOptions:
    """Editor parameters of the transitional path NLP (METHOD.md section 8, FORMATS.md
    ``[path]``; used by `mhvcsp.paths`). The script's ``[path]`` table gives the first five.

    Attributes
    ----------
    delta : float
        Share of the acceleration terms, in [0, 1]; ``1 - delta`` goes to the velocity terms.
    lam : float
        The script's ``lambda``: weight of the facing terms relative to the root terms, >= 0.
    alpha : float
        Steepness of the sigmoid velocity weights, >= 0 (per m/frame for roots, per rad/frame
        for facings).
    v_k : float
        Root speed (m/frame) at which ``w^C`` is 1/2.
    r_k : float
        Facing turn rate (rad/frame) at which ``w^F`` is 1/2.
    covariant : bool
        Compare differences in each frame's edited orientation (see `mhvcsp.paths`).
    tol, max_iter :
        IPOPT's convergence tolerance and iteration limit.
    clearance : float
        Metres kept between the two actors' body proxies on the frames the collision-free
        paths constrain (`mhvcsp.collisions`), >= 0.
    collisions : bool
        Keep the forbidden pairs apart on every transitional frame (METHOD.md section 8).
    stretch : float
        Largest factor by which a transitional segment's source frames may be slowed down (and
        sped up) where moving the roots cannot keep the bodies apart (`mhvcsp.avoid`): a
        monotone re-timing with both ends fixed, tried only for such frames. 1 (the default)
        never re-times.
    """

    delta: float = 0.5
    lam: float = 1.0
    alpha: float = 20.0
    v_k: float = 0.02
    r_k: float = 0.02
    covariant: bool = True
    tol: float = 1e-10
    max_iter: int = 200
    clearance: float = 0.02
    collisions: bool = True
    stretch: float = 1.0

    def __post_init__(self):
        checks = {
            "delta": (0.0 <= self.delta <= 1.0, "a number in [0, 1]"),
            "lam": (self.lam >= 0.0, "a number >= 0"),
            "alpha": (self.alpha >= 0.0, "a number >= 0"),
            "v_k": (self.v_k >= 0.0, "a speed >= 0 in metres per frame"),
            "r_k": (self.r_k >= 0.0, "a turn rate >= 0 in radians per frame"),
            "tol": (self.tol > 0.0, "a positive number"),
            "clearance": (self.clearance >= 0.0, "a distance >= 0 in metres"),
            "stretch": (1.0 <= self.stretch <= 8.0,
                        "a factor in [1, 8] (1: never re-time a transitional segment)"),
        }
        for name, (ok, what) in checks.items():
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and ok):
                raise ValueError(f"path option {name} = {value!r} is invalid; set it to {what}")
        if not isinstance(self.collisions, bool):
            raise ValueError(f"path option collisions = {self.collisions!r} is invalid; set it "
                             "to true or false")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 0):
            raise ValueError(f"path option max_iter = {self.max_iter!r} is invalid; set it to "
                             f"an integer >= 0")

    @classmethod
    def from_mapping(cls, table) -> "PathOptions":
        """Options from a mapping such as a script's ``[path]`` table (``lambda`` is accepted
        for ``lam``); an unknown name is a `ValueError` naming the closest one."""
        d = dict(table)
        if "lambda" in d:
            d["lam"] = d.pop("lambda")
        names = set(cls.__dataclass_fields__)
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(
                f"unknown path option {unknown[0]!r}{suggest(unknown[0], names | {'lambda'})}; "
                f"use one of {sorted(names | {'lambda'})}"
            )
        return cls(**d)


@dataclass(frozen=True)
class EditScript:
    """A validated edit script, every default filled in.

    Attributes
    ----------
    source : str
        The script's file (or the `source_name` given to `parse_script`), for messages.
    base_dir : str
        Absolute folder that relative paths are resolved against.
    fps : float
    units : str
        ``"m"``, ``"cm"`` or ``"mm"``: units of every input mesh and head track.
    up : str
        ``"z"`` or ``"y"``: up axis of the inputs.
    grid : GridOptions
    actors : dict[str, ActorSpec]
        Every actor, in script order (a classic script: ``"A"`` and ``"B"``).
    keys : tuple of KeySpec
        In time order.
    path : PathOptions
    capture_frames : dict[str, int] or None
        Frame count of each actor's capture when `load_script` checked the inputs.
    anchor : str
        The actor that stays where it was captured (default the first actor); every other
        actor is placed.
    """

    source: str
    base_dir: str
    fps: float
    units: str
    up: str
    grid: GridOptions
    actors: dict[str, ActorSpec]
    keys: tuple[KeySpec, ...]
    path: PathOptions
    capture_frames: dict[str, int] | None = None
    anchor: str = "A"

    @property
    def actor_names(self) -> tuple[str, ...]:
        """Every actor's name, in script order."""
        return tuple(self.actors)

    @property
    def is_pair(self) -> bool:
        """A classic two-actor script: actors A and B, every key between them, anchor A."""
        return (tuple(self.actors) == ACTOR_NAMES and self.anchor == "A"
                and all(k.between == ACTOR_NAMES for k in self.keys))

    def keys_of(self, actor: str) -> tuple[KeySpec, ...]:
        """The key segments `actor` takes part in, in time order."""
        return tuple(k for k in self.keys if actor in k.between)

    @property
    def unit_scale(self) -> float:
        """Metres per input unit."""
        return UNITS[self.units]

    def key(self, name: str) -> KeySpec:
        """The key segment called `name`; ScriptError naming the choices otherwise."""
        for key in self.keys:
            if key.name == name:
                return key
        names = [k.name for k in self.keys]
        raise ScriptError(
            f"{self.source}: there is no key segment named {name!r}{suggest(name, names)}; "
            f"the script has {names}"
        )

    def to_dict(self) -> dict[str, Any]:
        """The script as a plain TOML-shaped dict with every default written out.

        Paths inside `base_dir` are written relative to it, so ``parse_script(s.to_dict(),
        base_dir=s.base_dir)`` gives the same script back. Used for result.json provenance.
        """
        def rel(p: str) -> str:
            inside = _inside(p, self.base_dir)
            return os.path.relpath(p, self.base_dir).replace(os.sep, "/") if inside else p

        actors = {}
        for name, spec in self.actors.items():
            if spec.bvh is not None:
                actors[name] = _bvh_dict(spec.bvh, rel)
                continue
            entry: dict[str, Any] = {"frames": rel(spec.parts["body"])}
            extra = {k: rel(v) for k, v in spec.parts.items() if k != "body"}
            if extra:
                entry["parts"] = extra
            if spec.head is not None:
                entry["head"] = rel(spec.head)
            entry["gaze"] = list(spec.gaze)
            entry["eye_height"] = spec.eye_height
            actors[name] = entry
        keys = []
        for k in self.keys:
            entry = {"name": k.name}
            if k.between != ACTOR_NAMES:
                entry["between"] = list(k.between)
            entry.update({k.between[0]: list(k.A), k.between[1]: list(k.B), "type": k.type})
            if k.mode is not None:
                entry["mode"] = k.mode
            if k.watch:
                entry["watch"] = list(k.watch)
            entry["parts"] = [WHOLE if p is None else p for p in k.parts]
            entry["forbid"] = [[WHOLE if p is None else p for p in pair] for pair in k.forbid]
            if k.visibility is not None:
                vis: dict[str, Any] = {"half_angle": k.visibility.half_angle,
                                       "occlusion": k.visibility.occlusion}
                if k.visibility.range is not None:
                    vis["range"] = k.visibility.range
                if k.visibility.frames is not None:
                    vis["frames"] = list(k.visibility.frames)
                entry["visibility"] = vis
            entry["tolerance"] = {"frames": k.tolerance.frames, "contact": k.tolerance.contact}
            bounds = {n: list(v) for n in _BOUNDS_KEYS
                      if (v := getattr(k.bounds, n)) is not None}
            if bounds:
                entry["bounds"] = bounds
            if k.shift is not None:
                entry["shift"] = list(k.shift)
            keys.append(entry)
        p = self.path
        return {
            "fps": self.fps, "units": self.units, "up": self.up,
            "grid": {"voxel": self.grid.voxel, "step_xy": self.grid.step_xy,
                     "step_deg": self.grid.step_deg,
                     **({} if self.grid.refine is None else {"refine": self.grid.refine})},
            **({"anchor": self.anchor} if self.anchor != next(iter(self.actors)) else {}),
            "actors": actors,
            "key": keys,
            "path": {"delta": p.delta, "lambda": p.lam, "alpha": p.alpha, "v_k": p.v_k,
                     "r_k": p.r_k, "clearance": p.clearance, "collisions": p.collisions,
                     **({} if p.stretch == 1.0 else {"stretch": p.stretch})},
        }


# ---------------------------------------------------------------------------------------
# public functions
# ---------------------------------------------------------------------------------------


def load_script(path: str | os.PathLike, *, check_inputs: bool = True) -> EditScript:
    """Read, parse and validate the edit script at `path`.

    With `check_inputs` (default) the frame files of every part are counted (not loaded), the
    head tracks must exist, every part of an actor must have the same number of frames and
    every key range must lie inside its capture; the counts are kept in
    ``EditScript.capture_frames``.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        hint = "it is a folder; name the .toml file inside it" if path.is_dir() else \
            "check the path"
        raise InputNotFoundError(f"edit script {path} does not exist or is not a file; {hint}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScriptError(f"{path}: cannot be read as UTF-8 text ({exc}); save it as UTF-8 TOML"
                          ) from exc
    script = parse_script(text, base_dir=path.absolute().parent, source_name=str(path))
    if check_inputs:
        script = _check_inputs(script)
    return script


def parse_script(
    text_or_dict: str | Mapping[str, Any],
    *,
    base_dir: str | os.PathLike = ".",
    source_name: str = "<script>",
) -> EditScript:
    """Validate a script given as TOML text or as an already parsed dict.

    Relative paths are resolved against `base_dir` and must stay inside it; `source_name`
    names the script in messages. No file is opened (see `check_inputs`).
    """
    ctx = _Ctx(source_name, os.path.normpath(os.path.abspath(os.fspath(base_dir))))
    if isinstance(text_or_dict, str):
        try:
            data = tomllib.loads(text_or_dict)
        except tomllib.TOMLDecodeError as exc:
            raise ScriptError(f"{source_name}: is not valid TOML ({exc}); fix the syntax there"
                              ) from exc
    elif isinstance(text_or_dict, Mapping):
        data = text_or_dict
    else:
        raise ScriptError(
            f"{source_name}: an edit script must be TOML text or a dict, "
            f"got {type(text_or_dict).__name__}"
        )
    return _parse(ctx, data)


def _check_inputs(script: EditScript) -> EditScript:
    """Count every part's frames and check head tracks and key ranges against the captures.

    Returns the script with `capture_frames` filled in. Frame files are listed, not opened.
    """
    from .sequence import frame_count

    counts: dict[str, int] = {}
    for name, spec in script.actors.items():
        if spec.bvh is not None:
            counts[name] = _bvh_frames(script, name)
            continue
        n_body = None
        for part, source in spec.parts.items():
            where = f"actors.{name}.frames" if part == "body" else f"actors.{name}.parts.{part}"
            n = frame_count(source, what=f"{script.source}: {where}")
            if n_body is None:
                n_body = n
            elif n != n_body:
                raise ScriptError(
                    f"{script.source}: {where} has {n} frames but actors.{name}.frames has "
                    f"{n_body}; every part of an actor needs one file per frame"
                )
        if spec.head is not None and not os.path.isfile(spec.head):
            raise InputNotFoundError(
                f"{script.source}: actors.{name}.head file {spec.head} does not exist; "
                f"fix the path or remove 'head' to use gaze and eye_height"
            )
        counts[name] = int(n_body)
    for key in script.keys:
        for role, actor in zip("AB", key.between):
            start, stop = getattr(key, role)
            if stop > counts[actor]:
                raise KeyRangeError(
                    f"{script.source}: key[{key.index}].{actor} = [{start}, {stop}] ends beyond "
                    f"the capture of actor {actor}, which has {counts[actor]} frames "
                    f"(0..{counts[actor] - 1}); the end is exclusive, use at most {counts[actor]}"
                )
    return replace(script, capture_frames=counts)


check_inputs = _check_inputs


def _bvh_dict(b: BvhSpec, rel) -> dict[str, Any]:
    entry: dict[str, Any] = {"bvh": rel(b.path)}
    if b.scale is not None and b.units is None:
        entry["bvh_scale"] = b.scale
    elif b.units is not None:
        entry["bvh_units"] = b.units
    entry.update(bvh_up=b.up, start=b.start, mirror=b.mirror, delay=b.delay, radius=b.radius,
                 remesh=b.remesh, gaze_axis=list(b.gaze_axis), head_joint=b.head_joint)
    if b.stop is not None:
        entry["stop"] = b.stop
    if b.props:
        props = {}
        for part, p in b.props.items():
            props[part] = {"joint": p.joint, "length": p.length, "offset": list(p.offset),
                           "radius": p.radius}
            if p.axis is not None:
                props[part]["axis"] = list(p.axis)
        entry["props"] = props
    return entry


def _bvh_frames(script: EditScript, name: str) -> int:
    """Frames of a BVH actor at the script's fps; checks its rows and joint names."""
    from .bvh import BvhError, read_bvh, resample_frames

    b = script.actors[name].bvh
    where = f"{script.source}: actors.{name}"
    if not os.path.isfile(b.path):
        raise InputNotFoundError(f"{where}.bvh file {b.path} does not exist; check the path")
    try:
        clip = read_bvh(b.path)
    except BvhError as exc:
        raise ScriptError(f"{where}.bvh: {exc}") from None
    stop = clip.n_frames if b.stop is None else b.stop
    if stop > clip.n_frames or b.start >= stop:
        raise ScriptError(f"{where}: start = {b.start}, stop = {stop} do not fit the "
                          f"{clip.n_frames} motion rows of {b.path}; use 0 <= start < stop <= "
                          f"{clip.n_frames}")
    joints = [n for n, e in zip(clip.skeleton.names, clip.skeleton.end) if not e]
    checks = [(f"{where}.head_joint", b.head_joint)]
    checks += [(f"{where}.props.{part}.joint", p.joint) for part, p in b.props.items()]
    for keypath, joint in checks:
        if joint not in joints:
            raise ScriptError(f"{keypath}: {b.path} has no joint {joint!r}"
                              f"{_suggest(joint, joints)}; its joints are {', '.join(joints)}")
    n = len(resample_frames(clip.n_frames, clip.fps, script.fps, start=b.start, stop=stop))
    return n + b.delay


# ---------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Ctx:
    source: str
    base_dir: str

    def error(self, keypath: str, what: str, cls=ScriptError) -> ScriptError:
        where = f"{keypath}: " if keypath else ""
        return cls(f"{self.source}: {where}{what}")


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        return "an array"
    if isinstance(value, Mapping):
        return "a table"
    return f"a {type(value).__name__}"


def _suggest(word: Any, choices) -> str:
    """Like `errors.suggest`, preferring a match that differs only in case."""
    for choice in choices:
        if str(word).lower() == choice.lower():
            return f" (did you mean {choice!r}?)"
    return suggest(str(word), choices)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _table(ctx: _Ctx, value: Any, path: str, allowed: tuple[str, ...]) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ctx.error(path, f"must be a table, got {_kind(value)}")
    for key in value:
        if not isinstance(key, str) or key not in allowed:
            raise ctx.error(
                _join(path, str(key)),
                f"unknown key{_suggest(key, allowed)}; allowed here: {', '.join(allowed)}",
            )
    return value


def _number(ctx: _Ctx, table: Mapping, key: str, path: str, default: float | None, *,
            lo: float | None = None, lo_open: bool = False, hi: float | None = None,
            unit: str = "") -> float | None:
    full = _join(path, key)
    if key not in table:
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ctx.error(full, f"must be a number{unit}, got {_kind(value)} {value!r}")
    value = _as_float(value)
    if not math.isfinite(value):
        raise ctx.error(full, f"must be a finite number{unit}, got {value!r}")
    if lo is not None and (value <= lo if lo_open else value < lo):
        rel = "greater than" if lo_open else "at least"
        raise ctx.error(full, f"must be {rel} {lo:g}{unit}, got {value:g}")
    if hi is not None and value > hi:
        raise ctx.error(full, f"must be at most {hi:g}{unit}, got {value:g}")
    return value


def _as_float(value: int | float) -> float:
    """float(value), with integers too large for a float mapped to infinity."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def _is_finite_number(value: Any) -> bool:
    return (not isinstance(value, bool) and isinstance(value, (int, float))
            and math.isfinite(_as_float(value)))


def _integer(ctx: _Ctx, value: Any, path: str, *, lo: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            raise ctx.error(path, f"must be an integer, got {value!r} (write {int(value)})")
        raise ctx.error(path, f"must be an integer, got {_kind(value)} {value!r}")
    if lo is not None and value < lo:
        raise ctx.error(path, f"must be at least {lo}, got {value}")
    return int(value)


def _string(ctx: _Ctx, value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise ctx.error(path, f"must be a string, got {_kind(value)} {value!r}")
    return value


def _choice(ctx: _Ctx, value: Any, path: str, choices: tuple[str, ...]) -> str:
    value = _string(ctx, value, path)
    if value not in choices:
        raise ctx.error(
            path, f"{value!r} is not one of {', '.join(repr(c) for c in choices)}"
                  f"{_suggest(value, choices)}"
        )
    return value


def _pair(ctx: _Ctx, value: Any, path: str, what: str) -> list:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        got = f"{len(value)} values" if isinstance(value, (list, tuple)) else _kind(value)
        raise ctx.error(path, f"must be {what}, got {got}")
    return list(value)


def _interval(ctx: _Ctx, value: Any, path: str, *, lo: float, hi: float, unit: str
              ) -> tuple[float, float]:
    pair = _pair(ctx, value, path, f"[lo, hi] in {unit}")
    out = []
    for i, v in enumerate(pair):
        if not _is_finite_number(v):
            raise ctx.error(f"{path}[{i}]", f"must be a finite number of {unit}, got {v!r}")
        if not lo <= v <= hi:
            raise ctx.error(f"{path}[{i}]", f"must lie in [{lo:g}, {hi:g}] {unit}, got {v:g}")
        out.append(float(v))
    if out[0] > out[1]:
        raise ctx.error(path, f"is reversed ({out[0]:g} > {out[1]:g}); write [{out[1]:g}, "
                              f"{out[0]:g}]")
    return out[0], out[1]


def _inside(path: str, base: str) -> bool:
    try:
        return os.path.commonpath([path, base]) == base
    except ValueError:
        return False


def _check_pattern(ctx: _Ctx, text: str, keypath: str) -> None:
    """A frame pattern has exactly one kind of field, ``{frame}`` with an integer format spec."""
    try:
        fields = list(string.Formatter().parse(text))
    except ValueError as exc:
        raise ctx.error(keypath, f"is not a valid frame pattern ({exc}); write e.g. "
                                 f"\"A/body_{{frame:04d}}.ply\" "
                                 f"(use {{{{ }}}} for a literal brace)") from exc
    names = [f[1] for f in fields if f[1] is not None]
    for name, spec, conv in ((f[1], f[2], f[3]) for f in fields if f[1] is not None):
        if name != "frame" or conv is not None or "{" in (spec or ""):
            raise ctx.error(keypath, f"has the field {{{name}}}; a frame pattern may only use "
                                     f"{{frame}} or {{frame:04d}}-style fields"
                                     f"{suggest(name, ['frame'])}")
        try:
            format(0, spec or "")
        except (ValueError, TypeError):
            raise ctx.error(keypath, f"has the format spec {spec!r}, which does not format an "
                                     f"integer; use e.g. {{frame:04d}}") from None
    if not names:
        raise ctx.error(keypath, "contains '{' but no {frame} field; write e.g. "
                                 "\"A/body_{frame:04d}.ply\"")
    directory = os.path.dirname(text)
    if "{" in directory.replace("{{", ""):
        raise ctx.error(keypath, "puts {frame} in a folder name; only the file name may vary "
                                 "with the frame")


def _path(ctx: _Ctx, value: Any, keypath: str, *, pattern_ok: bool) -> str:
    text = _string(ctx, value, keypath)
    if not text.strip():
        raise ctx.error(keypath, "is an empty path; give a file, folder or frame pattern")
    if "\x00" in text:
        raise ctx.error(keypath, "contains a NUL character; give a plain path")
    is_pattern = pattern_ok and ("{" in text or "}" in text)
    if is_pattern:
        _check_pattern(ctx, text, keypath)
    expanded = os.path.expanduser(text)
    if os.path.isabs(expanded):
        warnings.warn(
            f"{ctx.source}: {keypath} is the absolute path {text!r}; the script will not work "
            f"when its folder moves, prefer a path relative to the script's folder",
            ScriptWarning, stacklevel=4,
        )
        return os.path.normpath(expanded)
    full = os.path.normpath(os.path.join(ctx.base_dir, expanded))
    if not _inside(full, ctx.base_dir):
        raise ctx.error(keypath, f"{text!r} leaves the script's folder {ctx.base_dir}; keep "
                                 f"inputs inside it or give an absolute path")
    return full


def _parse(ctx: _Ctx, data: Mapping[str, Any]) -> EditScript:
    top = _table(ctx, data, "", _TOP_KEYS)
    fps = _number(ctx, top, "fps", "", 25.0, lo=0.0, lo_open=True, unit=" frames per second")
    units = _choice(ctx, top.get("units", "m"), "units", tuple(UNITS))
    up = _choice(ctx, top.get("up", "z"), "up", UP_AXES)

    grid_t = _table(ctx, top.get("grid", {}), "grid", _GRID_KEYS)
    lengths = {}
    for name in ("voxel", "step_xy"):
        v = _number(ctx, grid_t, name, "grid", 0.010, lo=0.0, lo_open=True, unit=" metres")
        if v > 1.0:
            raise ctx.error(f"grid.{name}", f"is {v:g} metres, more than 1 m; it is in metres "
                                            f"(did you mean {v / 1000:g}?)")
        lengths[name] = v
    step_deg = _number(ctx, grid_t, "step_deg", "grid", 2.0, lo=0.0, lo_open=True, hi=360.0,
                       unit=" degrees")
    if step_deg < 0.001:
        raise ctx.error("grid.step_deg", f"{step_deg:g} degrees is too fine a rotation step; use "
                                         f"at least 0.001 (the paper uses 2.0)")
    turns = 360.0 / step_deg
    if abs(turns - round(turns)) > 1e-6:
        near = 360.0 / max(1, round(turns))
        raise ctx.error("grid.step_deg", f"{step_deg:g} does not divide 360 degrees; use a "
                                         f"divisor such as {near:g}")
    grid = GridOptions(voxel=lengths["voxel"], step_xy=lengths["step_xy"], step_deg=step_deg,
                       refine=(_bool(ctx, grid_t, "refine", "grid", False)
                               if "refine" in grid_t else None))

    if "actors" not in top:
        raise ctx.error("actors", "is missing; add [actors.A] and [actors.B] tables with "
                                  "their frames")
    actors_t = top["actors"]
    if not isinstance(actors_t, Mapping):
        raise ctx.error("actors", f"must be a table of [actors.NAME] tables, got "
                                  f"{_kind(actors_t)}")
    for name in actors_t:
        if not isinstance(name, str) or not _ACTOR_RE.match(name) or name in _KEY_FIELDS:
            raise ctx.error(f"actors.{name}", f"is not a valid actor name; use letters, digits "
                                              f"or '_', starting with a letter, and none of "
                                              f"{', '.join(_KEY_FIELDS)} (e.g. A, B, C)")
    if len(actors_t) < 2:
        missing = next((n for n in ACTOR_NAMES if n not in actors_t), "B")
        raise ctx.error(f"actors.{missing}", f"is missing; add an [actors.{missing}] table "
                                             f"with its frames (a scene needs two actors or "
                                             f"more)")
    actors = {name: _parse_actor(ctx, actors_t[name], name, units, up) for name in actors_t}
    anchor = _choice(ctx, top.get("anchor", next(iter(actors))), "anchor", tuple(actors))

    if "key" not in top:
        raise ctx.error("key", "is missing; add at least one [[key]] table (a key segment pair)")
    keys_v = top["key"]
    if not isinstance(keys_v, (list, tuple)):
        raise ctx.error("key", f"must be an array of tables ([[key]]), got {_kind(keys_v)}")
    if not keys_v:
        raise ctx.error("key", "is empty; add at least one [[key]] table")
    keys: list[KeySpec] = []
    for i, kv in enumerate(keys_v):
        keys.append(_parse_key(ctx, kv, i, actors, grid, keys))
    _check_connected(ctx, actors, keys, anchor)

    path_t = _table(ctx, top.get("path", {}), "path", _PATH_KEYS)
    path = PathOptions(
        delta=_number(ctx, path_t, "delta", "path", 0.5, lo=0.0, hi=1.0),
        lam=_number(ctx, path_t, "lambda", "path", 1.0, lo=0.0),
        alpha=_number(ctx, path_t, "alpha", "path", 20.0, lo=0.0),
        v_k=_number(ctx, path_t, "v_k", "path", 0.02, lo=0.0, unit=" metres per frame"),
        r_k=_number(ctx, path_t, "r_k", "path", 0.02, lo=0.0),
        clearance=_number(ctx, path_t, "clearance", "path", 0.02, lo=0.0, unit=" metres"),
        collisions=_bool(ctx, path_t, "collisions", "path", True),
        stretch=_number(ctx, path_t, "stretch", "path", 1.0, lo=1.0, hi=8.0,
                        unit=" (a re-timing factor; 1 never re-times)"),
    )
    return EditScript(source=ctx.source, base_dir=ctx.base_dir, fps=fps, units=units, up=up,
                      grid=grid, actors=actors, keys=tuple(keys), path=path, anchor=anchor)


def _check_connected(ctx: _Ctx, actors: dict, keys: list[KeySpec], anchor: str) -> None:
    """Every actor meets the anchor through a chain of key segments (so it can be placed)."""
    reached, frontier = {anchor}, [anchor]
    while frontier:
        here = frontier.pop()
        for k in keys:
            if here in k.between:
                other = k.between[1] if k.between[0] == here else k.between[0]
                if other not in reached:
                    reached.add(other)
                    frontier.append(other)
    for name in actors:
        if name in reached:
            continue
        mine = [k for k in keys if name in k.between]
        if not mine:
            what = "is in no key segment, so nothing places it"
        else:
            what = (f"is not connected to the anchor {anchor} by key segments (its keys "
                    f"{', '.join(k.name for k in mine)} meet only "
                    f"{', '.join(sorted({a for k in mine for a in k.between} - {name}))})")
        raise ctx.error(f"actors.{name}", f"{what}; add a [[key]] with between = "
                                          f"[\"{anchor}\", \"{name}\"] (or with an actor "
                                          f"that is connected), or remove the actor")


def _parse_actor(ctx: _Ctx, value: Any, name: str, units: str, up: str) -> ActorSpec:
    where = f"actors.{name}"
    t = _table(ctx, value, where, _ACTOR_KEYS)
    if "bvh" in t:
        return _parse_bvh_actor(ctx, t, name)
    for key in _BVH_ONLY:
        if key in t:
            raise ctx.error(f"{where}.{key}", "applies only to a motion-capture actor given by "
                                              "bvh = \"file.bvh\"; remove it or add bvh")
    if "frames" not in t:
        raise ctx.error(f"{where}.frames", "is missing; give a frame pattern such as "
                                           f"\"{name}/body_{{frame:04d}}.ply\" or a folder")
    parts = {"body": _path(ctx, t["frames"], f"{where}.frames", pattern_ok=True)}
    if "parts" in t:
        pt = t["parts"]
        if not isinstance(pt, Mapping):
            raise ctx.error(f"{where}.parts", f"must be a table of part = frame pattern, got "
                                              f"{_kind(pt)}")
        for part, src in pt.items():
            kp = f"{where}.parts.{part}"
            if not isinstance(part, str) or not _PART_RE.match(part):
                raise ctx.error(kp, "is not a valid part name; use letters, digits, '_' or '-', "
                                    "starting with a letter")
            if part == "body":
                raise ctx.error(kp, f"repeats the part 'body', which is {where}.frames; give "
                                    f"this part another name")
            parts[part] = _path(ctx, src, kp, pattern_ok=True)
    head = _path(ctx, t["head"], f"{where}.head", pattern_ok=False) if "head" in t else None

    gaze = (1.0, 0.0, 0.0)
    if "gaze" in t:
        g = t["gaze"]
        if not isinstance(g, (list, tuple)) or len(g) != 3:
            raise ctx.error(f"{where}.gaze", "must be three numbers [x, y, z] in the input axes")
        for i, c in enumerate(g):
            if not _is_finite_number(c):
                raise ctx.error(f"{where}.gaze[{i}]", f"must be a finite number, got {c!r}")
        gaze = tuple(float(c) for c in g)
        horizontal = (gaze[0], gaze[2]) if up == "y" else (gaze[0], gaze[1])
        if math.hypot(*horizontal) < 1e-9:
            raise ctx.error(f"{where}.gaze", f"{list(gaze)} has no horizontal component (up is "
                                             f"{up!r}); the facing needs one, e.g. [1, 0, 0]")
    eye_height = _number(ctx, t, "eye_height", where, DEFAULT_EYE_HEIGHT_M / UNITS[units],
                         lo=0.0, lo_open=True, unit=f" {units}")
    metres = eye_height * UNITS[units]
    if not 0.05 <= metres <= 5.0:
        what = (f"is {eye_height:g} {units} = {metres:g} m, not a person's eye height; it is in "
                f"the script's units ({units!r}), e.g. {DEFAULT_EYE_HEIGHT_M / UNITS[units]:g}")
        if head is None:
            raise ctx.error(f"{where}.eye_height", what)
        # unused while a head track is given: say so, but do not stop
        warnings.warn(f"{ctx.source}: {where}.eye_height: {what}", ScriptWarning, stacklevel=3)
    return ActorSpec(name=name, parts=parts, head=head, gaze=gaze, eye_height=eye_height)


def _vector(ctx: _Ctx, value: Any, keypath: str, *, nonzero: bool) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ctx.error(keypath, f"must be three numbers [x, y, z], got {_kind(value)}")
    for i, c in enumerate(value):
        if not _is_finite_number(c):
            raise ctx.error(f"{keypath}[{i}]", f"must be a finite number, got {c!r}")
    out = tuple(float(c) for c in value)
    if nonzero and math.hypot(*out) < 1e-9:
        raise ctx.error(keypath, "is the zero vector; give a direction such as [0, 0, 1]")
    return out


def _bool(ctx: _Ctx, t: Mapping, key: str, where: str, default: bool) -> bool:
    v = t.get(key, default)
    if not isinstance(v, bool):
        raise ctx.error(f"{where}.{key}", f"must be true or false, got {_kind(v)}")
    return v


def _parse_bvh_actor(ctx: _Ctx, t: Mapping[str, Any], name: str) -> ActorSpec:
    """``[actors.X] bvh = "file.bvh"`` and its options (see `BvhSpec`)."""
    where = f"actors.{name}"
    for key in ("frames", "parts", "head", "gaze", "eye_height"):
        if key in t:
            hint = {"parts": "give props = { name = { joint = ..., length = ... } } instead",
                    "head": "the head track comes from the skeleton's head_joint",
                    "gaze": "use gaze_axis (the head joint's forward axis) instead",
                    "eye_height": "the eye comes from the skeleton's head_joint"}.get(
                        key, "the frames are generated from the BVH file")
            raise ctx.error(f"{where}.bvh", f"cannot be combined with {key}; {hint}, remove "
                                            f"{key} (or bvh)")
    path = _path(ctx, t["bvh"], f"{where}.bvh", pattern_ok=False)
    if "bvh_units" in t and "bvh_scale" in t:
        raise ctx.error(f"{where}.bvh_scale", "and bvh_units both give the BVH file's unit; "
                                              "keep one")
    units = None
    scale = _number(ctx, t, "bvh_scale", where, None, lo=0.0, lo_open=True,
                    unit=" metres per file unit")
    if "bvh_units" in t:
        units = _choice(ctx, t["bvh_units"], f"{where}.bvh_units", BVH_UNIT_NAMES)
        from .bvh import BVH_UNITS

        scale = BVH_UNITS[units]
    up = _choice(ctx, t.get("bvh_up", "y"), f"{where}.bvh_up", ("y", "z"))
    start = _integer(ctx, t["start"], f"{where}.start", lo=0) if "start" in t else 0
    stop = _integer(ctx, t["stop"], f"{where}.stop", lo=1) if "stop" in t else None
    if stop is not None and stop <= start:
        raise ctx.error(f"{where}.stop", f"{stop} is not after start = {start}; the clip is "
                                         f"rows start .. stop - 1 of the file")
    delay = _integer(ctx, t["delay"], f"{where}.delay", lo=0) if "delay" in t else 0
    radius = _number(ctx, t, "radius", where, 0.05, lo=0.0, lo_open=True, unit=" metres")
    if radius > 0.5:
        raise ctx.error(f"{where}.radius", f"is {radius:g} metres, not a limb's radius; it is "
                                           f"in metres (e.g. 0.05)")
    props = {}
    if "props" in t:
        pt = t["props"]
        if not isinstance(pt, Mapping):
            raise ctx.error(f"{where}.props", f"must be a table of name = {{ joint = ..., "
                                              f"length = ... }}, got {_kind(pt)}")
        for part, spec in pt.items():
            kp = f"{where}.props.{part}"
            if not isinstance(part, str) or not _PART_RE.match(part) or part == "body":
                raise ctx.error(kp, "is not a valid prop name; use letters, digits, '_' or '-', "
                                    "starting with a letter, and not 'body'")
            st = _table(ctx, spec, kp, _PROP_KEYS)
            for req in ("joint", "length"):
                if req not in st:
                    raise ctx.error(f"{kp}.{req}", "is missing; a prop needs joint = \"RightHand"
                                                   "\" and length = metres")
            length = _number(ctx, st, "length", kp, None, lo=0.0, lo_open=True, unit=" metres")
            if length > 5.0:
                raise ctx.error(f"{kp}.length", f"is {length:g} metres; it is in metres")
            props[part] = PropSpec(
                joint=_string(ctx, st["joint"], f"{kp}.joint"), length=length,
                offset=_vector(ctx, st["offset"], f"{kp}.offset", nonzero=False)
                if "offset" in st else (0.0, 0.0, 0.0),
                axis=_vector(ctx, st["axis"], f"{kp}.axis", nonzero=True)
                if "axis" in st else None,
                radius=_number(ctx, st, "radius", kp, 0.016, lo=0.0, lo_open=True,
                               unit=" metres"),
            )
    gaze_axis = _vector(ctx, t["gaze_axis"], f"{where}.gaze_axis", nonzero=True) \
        if "gaze_axis" in t else (0.0, 0.0, 1.0)
    head_joint = _string(ctx, t.get("head_joint", "Head"), f"{where}.head_joint")
    spec = BvhSpec(path=path, units=units, scale=scale, up=up, start=start, stop=stop,
                   mirror=_bool(ctx, t, "mirror", where, False), delay=delay, radius=radius,
                   remesh=_bool(ctx, t, "remesh", where, False), props=props,
                   gaze_axis=gaze_axis, head_joint=head_joint)
    parts = {"body": path, **{p: path for p in props}}
    return ActorSpec(name=name, parts=parts, bvh=spec)


def _part_name(ctx: _Ctx, value: Any, path: str, actor: ActorSpec) -> str | None:
    text = _string(ctx, value, path)
    if text == WHOLE:
        return None
    if text not in actor.parts:
        choices = list(actor.parts) + [WHOLE]
        raise ctx.error(path, f"actor {actor.name} has no part {text!r}{_suggest(text, choices)}; "
                              f"it has {', '.join(repr(c) for c in choices)} ('*' = whole actor)")
    return text


def _parse_key(ctx: _Ctx, value: Any, i: int, actors: dict[str, ActorSpec], grid: GridOptions,
               previous: list[KeySpec]) -> KeySpec:
    where = f"key[{i}]"
    if not isinstance(value, Mapping):
        raise ctx.error(where, f"must be a table, got {_kind(value)}")
    between = _between(ctx, value, where, actors)
    for other in actors:
        if other in value and other not in between:
            raise ctx.error(f"{where}.{other}", f"gives a range of actor {other}, but the key is "
                                                f"between {between[0]} and {between[1]}; set "
                                                f"between = [\"{between[0]}\", \"{other}\"] (or "
                                                f"the pair you mean) or remove {other}",
                            KeyRangeError)
    t = _table(ctx, value, where, _KEY_FIELDS + between)
    name = _string(ctx, t.get("name", f"key{i}"), f"{where}.name")
    if not _NAME_RE.match(name):
        raise ctx.error(f"{where}.name", f"{name!r} cannot be used as a file name; use letters, "
                                         f"digits, '_', '-' or '.'")
    for other in previous:
        if other.name == name:
            raise ctx.error(f"{where}.name", f"{name!r} is already the name of "
                                             f"key[{other.index}]; key names must be unique")
    ranges = {}
    for actor in between:
        kp = f"{where}.{actor}"
        if actor not in t:
            raise ctx.error(kp, f"is missing; every [[key]] pairs a range of {between[0]} with "
                                f"a range of {between[1]}, add {actor} = [start, stop]",
                            KeyRangeError)
        pair = _pair(ctx, t[actor], kp, "[start, stop] frame numbers (end exclusive)")
        start = _integer(ctx, pair[0], f"{kp}[0]", lo=0)
        stop = _integer(ctx, pair[1], f"{kp}[1]", lo=0)
        if stop <= start:
            what = "is empty" if stop == start else "is reversed"
            raise ctx.error(kp, f"[{start}, {stop}] {what}; the end is exclusive and must be "
                                f"greater than the start, e.g. [{min(start, stop)}, "
                                f"{max(start, stop) + (stop == start)}]", KeyRangeError)
        before = _previous_of(previous, actor)
        if before is not None:
            last = before.range(actor)
            if start < last[1]:
                raise ctx.error(kp, f"[{start}, {stop}] starts before key[{before.index}].{actor} "
                                    f"= [{last[0]}, {last[1]}] ends; keys must be in time order "
                                    f"without overlap, start at {last[1]} or later",
                                KeyRangeError)
        ranges[actor] = (start, stop)
    first, second = between

    if "type" not in t:
        raise ctx.error(f"{where}.type", f"is missing; give one of "
                                         f"{', '.join(INTERACTION_TYPES)}")
    itype = _choice(ctx, t["type"], f"{where}.type", INTERACTION_TYPES)
    mode = None
    if itype == "lateral&lateral":
        if "mode" not in t:
            raise ctx.error(f"{where}.mode", "is missing; lateral&lateral needs mode = "
                                             "\"always\", \"sometimes\" or \"never\"")
        mode = _choice(ctx, t["mode"], f"{where}.mode", LATERAL_MODES)
    elif "mode" in t:
        _choice(ctx, t["mode"], f"{where}.mode", LATERAL_MODES)
        # FORMATS.md's own example writes a mode beside end&end: accept it, ignored, and say so
        warnings.warn(f"{ctx.source}: {where}.mode applies only to type 'lateral&lateral', not "
                      f"{itype!r}; it is ignored, remove it", ScriptWarning, stacklevel=3)

    parts: tuple[str | None, str | None] = (None, None)
    if "parts" in t:
        pv = _pair(ctx, t["parts"], f"{where}.parts", f"[part of {first}, part of {second}]")
        parts = (_part_name(ctx, pv[0], f"{where}.parts[0]", actors[first]),
                 _part_name(ctx, pv[1], f"{where}.parts[1]", actors[second]))

    forbid: tuple = (("body", "body"),)
    if "forbid" in t:
        fv = t["forbid"]
        if not isinstance(fv, (list, tuple)):
            raise ctx.error(f"{where}.forbid", f"must be an array of [{first} part, {second} "
                                               f"part] pairs, got {_kind(fv)}")
        pairs = []
        for j, pair in enumerate(fv):
            kp = f"{where}.forbid[{j}]"
            pv = _pair(ctx, pair, kp, f"[{first} part, {second} part]")
            pairs.append((_part_name(ctx, pv[0], f"{kp}[0]", actors[first]),
                          _part_name(ctx, pv[1], f"{kp}[1]", actors[second])))
        forbid = tuple(dict.fromkeys(pairs))

    tau = min(ranges[first][1] - ranges[first][0], ranges[second][1] - ranges[second][0])
    visibility = None
    if "visibility" in t:
        vp = f"{where}.visibility"
        vt = _table(ctx, t["visibility"], vp, _VIS_KEYS)
        frames = None
        if "frames" in vt:
            fp = f"{vp}.frames"
            pair = _pair(ctx, vt["frames"], fp, "[start, stop] of the normalised key segment")
            a = _integer(ctx, pair[0], f"{fp}[0]", lo=0)
            b = _integer(ctx, pair[1], f"{fp}[1]", lo=0)
            if not a < b <= tau:
                raise ctx.error(fp, f"[{a}, {b}] must satisfy 0 <= start < stop <= {tau} (frames "
                                    f"of the normalised key segment, end exclusive)")
            frames = (a, b)
        occlusion = vt.get("occlusion", False)
        if not isinstance(occlusion, bool):
            raise ctx.error(f"{vp}.occlusion", f"must be true or false, got {_kind(occlusion)}")
        visibility = VisibilitySpec(
            half_angle=_number(ctx, vt, "half_angle", vp, 30.0, lo=0.0, lo_open=True, hi=90.0,
                               unit=" degrees"),
            range=_number(ctx, vt, "range", vp, None, lo=0.0, lo_open=True, unit=" metres"),
            occlusion=occlusion, frames=frames,
        )

    tp = f"{where}.tolerance"
    tt = _table(ctx, t.get("tolerance", {}), tp, _TOL_KEYS)
    tolerance = ToleranceSpec(
        frames=_integer(ctx, tt["frames"], f"{tp}.frames", lo=0) if "frames" in tt else 0,
        contact=_number(ctx, tt, "contact", tp, grid.voxel, lo=0.0, unit=" metres"),
    )
    if tolerance.contact > 1.0:
        raise ctx.error(f"{tp}.contact", f"is {tolerance.contact:g} metres; it is in metres "
                                         f"(did you mean {tolerance.contact / 1000:g}?)")

    bp = f"{where}.bounds"
    bt = _table(ctx, t.get("bounds", {}), bp, _BOUNDS_KEYS)
    bounds = BoundsSpec(
        L=_interval(ctx, bt["L"], f"{bp}.L", lo=0.0, hi=math.inf, unit="metres")
        if "L" in bt else None,
        theta_A=_interval(ctx, bt["theta_A"], f"{bp}.theta_A", lo=-180.0, hi=180.0,
                          unit="degrees") if "theta_A" in bt else None,
        theta_B=_interval(ctx, bt["theta_B"], f"{bp}.theta_B", lo=-180.0, hi=180.0,
                          unit="degrees") if "theta_B" in bt else None,
    )
    shift = None
    if "shift" in t:
        sp = f"{where}.shift"
        pair = _pair(ctx, t["shift"], sp, "[lo, hi] whole frames with lo <= 0 <= hi")
        lo, hi = _integer(ctx, pair[0], f"{sp}[0]"), _integer(ctx, pair[1], f"{sp}[1]")
        if not lo <= 0 <= hi:
            raise ctx.error(sp, f"[{lo}, {hi}] must hold 0 (lo <= 0 <= hi): it is how far B's "
                                f"range may slide either way, e.g. [{min(lo, 0)}, {max(hi, 0)}]")
        start, stop = ranges[second]
        if start + lo < 0:
            raise ctx.error(sp, f"[{lo}, {hi}] slides {second} = [{start}, {stop}] before frame "
                                f"0; use lo >= {-start}", KeyRangeError)
        before = _previous_of(previous, second)
        if before is not None and start + lo < before.range(second)[1]:
            last = before.range(second)
            raise ctx.error(sp, f"[{lo}, {hi}] slides {second} = [{start}, {stop}] into "
                                f"key[{before.index}].{second} = [{last[0]}, {last[1]}]; use "
                                f"lo >= {last[1] - start}", KeyRangeError)
        if before is not None and before.shift is not None and before.between[1] == second \
                and before.range(second)[1] + before.shift[1] > start + lo:
            raise ctx.error(sp, f"{second}'s range slid by {lo} can overlap "
                                f"key[{before.index}].{second} slid by {before.shift[1]}; narrow "
                                f"one of the shifts", KeyRangeError)
        shift = (lo, hi)
    watch = _watch(ctx, t["watch"], f"{where}.watch", actors, between) if "watch" in t else ()
    return KeySpec(index=i, name=name, A=ranges[first], B=ranges[second], type=itype, mode=mode,
                   parts=parts, forbid=forbid, visibility=visibility, tolerance=tolerance,
                   bounds=bounds, shift=shift, between=between, watch=watch)


def _watch(ctx: _Ctx, value, where: str, actors: dict, between) -> tuple[str, ...]:
    """A key's watchers: ``watch = ["C"]``, actors of the script other than the key's two."""
    names = tuple(actors)
    if not isinstance(value, list) or not value:
        raise ctx.error(where, f"must be a non-empty list of actor names, e.g. watch = "
                               f"[\"{next((n for n in names if n not in between), 'C')}\"]")
    out = []
    for j, v in enumerate(value):
        name = _actor_name(ctx, v, f"{where}[{j}]", actors)
        if name in between:
            raise ctx.error(f"{where}[{j}]", f"{name!r} is one of the key's two actors; a "
                                             f"watcher is a third actor (the key's own pair "
                                             f"has its visibility = {{...}}); remove it")
        if name in out:
            raise ctx.error(f"{where}[{j}]", f"names {name} twice; name each watcher once")
        out.append(name)
    return tuple(out)


def _actor_name(ctx: _Ctx, value, where: str, actors: dict) -> str:
    """`value`, the name of one of the script's `actors` (else an error naming them)."""
    name = _string(ctx, value, where)
    if name not in actors:
        names = tuple(actors)
        raise ctx.error(where, f"{name!r} is not an actor of this script"
                               f"{_suggest(name, names)}; the actors are {', '.join(names)}")
    return name


def _previous_of(previous: list[KeySpec], actor: str) -> KeySpec | None:
    """The last key of `previous` that `actor` takes part in."""
    return next((k for k in reversed(previous) if actor in k.between), None)


def _between(ctx: _Ctx, t: Mapping[str, Any], where: str, actors: dict) -> tuple[str, str]:
    """A key's two actors: ``between = ["A", "C"]``, default ``["A", "B"]``."""
    names = tuple(actors)
    if "between" not in t:
        missing = [n for n in ACTOR_NAMES if n not in actors]
        if missing:
            raise ctx.error(f"{where}.between", f"is missing and the default [\"A\", \"B\"] "
                                                f"names no actor {missing[0]}; name the key's "
                                                f"two actors, e.g. between = [\"{names[0]}\", "
                                                f"\"{names[1]}\"]")
        return ACTOR_NAMES
    pv = _pair(ctx, t["between"], f"{where}.between", "the key's two actors, e.g. [\"A\", \"C\"]")
    for j, v in enumerate(pv):
        _actor_name(ctx, v, f"{where}.between[{j}]", actors)
    if pv[0] == pv[1]:
        raise ctx.error(f"{where}.between", f"names {pv[0]} twice; a key segment is between "
                                            f"two different actors")
    return (pv[0], pv[1])
