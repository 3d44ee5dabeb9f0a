"""The edit script validator: defaults, round trip, every error names its key and the fix."""
from __future__ import annotations

import copy
import os
import warnings

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mhvcsp.errors import InputNotFoundError, ScriptError, SegmentError
from mhvcsp.inputs.script import (
    INTERACTION_TYPES, EditScript, KeyRangeError, PathOptions, ScriptWarning, load_script,
    parse_script,
)

GOOD = {
    "fps": 25,
    "units": "mm",
    "up": "y",
    "grid": {"voxel": 0.010, "step_xy": 0.010, "step_deg": 2.0},
    "actors": {
        "A": {"frames": "A/body_{frame:04d}.ply", "parts": {"sword": "A/sword_{frame:04d}.ply"},
              "head": "A/head.csv"},
        "B": {"frames": "B/body_{frame:04d}.ply", "parts": {"sword": "B/sword_{frame:04d}.ply"},
              "gaze": [1.0, 0.0, 0.0], "eye_height": 1700},
    },
    "key": [
        {"name": "attack-guard", "A": [4, 8], "B": [3, 9], "type": "end&end",
         "parts": ["sword", "sword"],
         "forbid": [["body", "body"], ["sword", "body"], ["body", "sword"]],
         "visibility": {"half_angle": 30.0}, "tolerance": {"frames": 1, "contact": 0.010},
         "bounds": {"L": [0.3, 2.0], "theta_A": [-90.0, 90.0]}},
        {"name": "dodge", "A": [10, 14], "B": [12, 15], "type": "lateral&lateral",
         "mode": "never"},
    ],
    "path": {"delta": 0.5, "lambda": 1.0, "alpha": 20.0, "v_k": 0.02, "r_k": 0.02},
}

# verbatim from FORMATS.md "Edit script"
FORMATS_EXAMPLE = '''
fps = 25              # frame rate of both captures
units = "mm"          # units of every input mesh and head track: "m", "cm" or "mm"
up = "y"              # up axis of the inputs: "z", or "y" (then (x, y, z) -> (x, -z, y))

[grid]
voxel = 0.010         # MHV voxel pitch, metres
step_xy = 0.010       # placement grid pitch, metres
step_deg = 2.0        # placement rotation step, degrees

[actors.A]
frames = "A/body_{frame:04d}.ply"        # the part named "body": a pattern, or a folder of frames in order
parts = { sword = "A/sword_{frame:04d}.ply" }   # more parts, same frame numbering
head = "A/head.csv"   # optional: header "frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z"
gaze = [1.0, 0.0, 0.0]   # used when there is no head track (input axes)
eye_height = 1.6         # used when there is no head track (input units)

[actors.B]
frames = "B/body_{frame:04d}.ply"
parts = { sword = "B/sword_{frame:04d}.ply" }
head = "B/head.csv"

[[key]]               # one table per key segment pair, in time order
name = "attack-guard"
A = [40, 62]          # frames of A's capture, end exclusive
B = [35, 61]
type = "end&end"      # end&start, start&end, end&end, start&start, end&lateral,
                      # lateral&end, start&lateral, lateral&start, lateral&lateral
mode = "never"        # lateral&lateral only: "always", "sometimes" or "never"
parts = ["sword", "sword"]                # interest volumes of A and of B (default: whole actors)
forbid = [["body", "body"], ["sword", "body"], ["body", "sword"]]   # fidelity pairs (A part, B part)
visibility = { half_angle = 30.0 }        # optional mutual visibility, degrees
tolerance = { frames = 0, contact = 0.010 }   # e_t in frames, e_c in metres
bounds = { L = [0.3, 2.0], theta_A = [-90.0, 90.0] }   # optional limits on the solutions

[path]                # transitional path optimisation, METHOD.md section 8
delta = 0.5
lambda = 1.0
alpha = 20.0
v_k = 0.02            # metres per frame
r_k = 0.02            # facing change per frame
'''


def _parse(data, base="/data/shoot"):
    return parse_script(data, base_dir=base, source_name="edit.toml")


_DELETE = object()


def _mutated(path, value, base=GOOD):
    data = copy.deepcopy(base)
    node = data
    for part in path[:-1]:
        node = node[part]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


# ---------------------------------------------------------------------------------------
# good scripts
# ---------------------------------------------------------------------------------------


def test_good_script_parses_with_defaults():
    s = _parse(GOOD)
    assert isinstance(s, EditScript)
    assert (s.fps, s.units, s.up, s.unit_scale) == (25.0, "mm", "y", 0.001)
    a = s.actors["A"]
    assert list(a.parts) == ["body", "sword"]
    assert a.frames == "/data/shoot/A/body_{frame:04d}.ply"
    assert a.head == "/data/shoot/A/head.csv"
    assert a.eye_height == pytest.approx(1600.0)        # default 1.6 m in millimetres
    assert s.actors["B"].head is None and s.actors["B"].eye_height == 1700.0
    k0, k1 = s.keys
    assert (k0.index, k0.name, k0.A, k0.B, k0.type, k0.mode) == (
        0, "attack-guard", (4, 8), (3, 9), "end&end", None)
    assert k0.parts == ("sword", "sword") and k0.tau == 4
    assert k0.forbid == (("body", "body"), ("sword", "body"), ("body", "sword"))
    assert k0.visibility.half_angle == 30.0 and k0.visibility.range is None
    assert k0.visibility.occlusion is False and k0.visibility.frames is None
    assert (k0.tolerance.frames, k0.tolerance.contact) == (1, 0.01)
    assert k0.bounds.L == (0.3, 2.0) and k0.bounds.theta_B is None and k0.bounds
    assert k1.mode == "never" and k1.parts == (None, None)
    assert k1.forbid == (("body", "body"),) and k1.visibility is None and not k1.bounds
    assert s.key("dodge") is k1
    with pytest.raises(ScriptError, match="did you mean 'dodge'"):
        s.key("dodg")


def test_minimal_script_gets_every_default():
    s = _parse({"actors": {"A": {"frames": "a"}, "B": {"frames": "b"}},
                "key": [{"A": [0, 2], "B": [0, 3], "type": "start&start"}]})
    assert (s.fps, s.units, s.up) == (25.0, "m", "z")
    assert (s.grid.voxel, s.grid.step_xy, s.grid.step_deg) == (0.010, 0.010, 2.0)
    p = s.path
    assert (p.delta, p.lam, p.alpha, p.v_k, p.r_k) == (0.5, 1.0, 20.0, 0.02, 0.02)
    assert p == PathOptions()  # the path NLP's own defaults
    k = s.keys[0]
    assert k.name == "key0" and k.tolerance.contact == 0.010 and k.tolerance.frames == 0
    assert s.actors["A"].gaze == (1.0, 0.0, 0.0) and s.actors["A"].eye_height == 1.6


def test_contact_defaults_to_one_voxel():
    data = _mutated(["grid", "voxel"], 0.02)
    del data["key"][1]["mode"]
    data["key"][1]["type"] = "end&lateral"
    assert _parse(data).keys[1].tolerance.contact == 0.02


def test_formats_example_parses_from_toml_text():
    # FORMATS.md gives eye_height = 1.6 with units = "mm": unused beside a head track, so a
    # warning (without a head track it is an error, see BAD)
    # and a mode beside end&end: ignored, with a warning. The example is kept verbatim.
    with pytest.warns(ScriptWarning) as record:
        s = _parse(FORMATS_EXAMPLE)
    messages = [str(w.message) for w in record]
    assert any("actors.A.eye_height: is 1.6 mm" in m for m in messages)
    assert any("key[0].mode applies only to type 'lateral&lateral'" in m for m in messages)
    assert s.keys[0].mode is None and s.keys[0].type == "end&end"
    assert s.keys[0].name == "attack-guard" and s.keys[0].A == (40, 62)
    assert s.actors["B"].head == "/data/shoot/B/head.csv"


def test_round_trip_through_to_dict():
    s = _parse(GOOD)
    d = s.to_dict()
    assert d["path"]["lambda"] == 1.0 and d["key"][1]["parts"] == ["*", "*"]
    assert d["actors"]["A"]["frames"] == "A/body_{frame:04d}.ply"
    again = parse_script(d, base_dir=s.base_dir, source_name="edit.toml")
    assert again == s
    import json
    json.dumps(d)  # provenance must be JSON-serialisable


def test_path_table_gives_the_path_nlp_options():
    table = {"delta": 0.3, "lambda": 2.5, "alpha": 7.0, "v_k": 0.04, "r_k": 0.01}
    s = _parse({**GOOD, "path": table})
    assert s.path == PathOptions.from_mapping(table) == PathOptions(
        delta=0.3, lam=2.5, alpha=7.0, v_k=0.04, r_k=0.01)
    assert (s.path.covariant, s.path.tol, s.path.max_iter) == (True, 1e-10, 200)


def test_whole_actor_star_and_empty_forbid():
    data = _mutated(["key", 0, "parts"], ["*", "sword"])
    data["key"][0]["forbid"] = []
    k = _parse(data).keys[0]
    assert k.parts == (None, "sword") and k.forbid == ()


def test_absolute_path_warns():
    data = _mutated(["actors", "A", "head"], "/elsewhere/head.csv")
    with pytest.warns(ScriptWarning, match=r"actors\.A\.head is the absolute path"):
        s = _parse(data)
    assert s.actors["A"].head == "/elsewhere/head.csv"


def test_every_interaction_type_is_accepted():
    for t in INTERACTION_TYPES:
        data = _mutated(["key", 0, "type"], t)
        if t == "lateral&lateral":
            data["key"][0]["mode"] = "always"
        assert _parse(data).keys[0].type == t


# ---------------------------------------------------------------------------------------
# bad scripts: (mutation path, value, key path in the message, the fix in the message)
# ---------------------------------------------------------------------------------------

BAD = [
    (["grid", "voxel"], -0.01, "grid.voxel", "greater than 0"),
    (["grid", "voxel"], 0, "grid.voxel", "greater than 0"),
    (["grid", "voxel"], 10, "grid.voxel", "did you mean 0.01?"),
    (["grid", "step_xy"], "1cm", "grid.step_xy", "must be a number"),
    (["grid", "step_deg"], 7.0, "grid.step_deg", "divisor such as"),
    (["grid", "step_deg"], 0, "grid.step_deg", "greater than 0"),
    (["grid", "voxle"], 0.01, "grid.voxle", "did you mean 'voxel'"),
    (["unit"], "mm", "unit", "did you mean 'units'"),
    (["units"], "inch", "units", "'m', 'cm', 'mm'"),
    (["up"], "x", "up", "'z', 'y'"),
    (["fps"], 0, "fps", "greater than 0"),
    (["fps"], True, "fps", "must be a number"),
    (["actors", "C"], {"frames": "C"}, "actors.C", "is in no key segment"),
    (["actors", "name"], {"frames": "C"}, "actors.name", "not a valid actor name"),
    (["key", 0, "between"], ["A", "D"], "key[0].between[1]", "the actors are A, B"),
    (["key", 0, "between"], ["A", "A"], "key[0].between", "two different actors"),
    (["actors", "B"], _DELETE, "actors.B", "add an [actors.B] table"),
    (["actors", "A", "frames"], _DELETE, "actors.A.frames", "give a frame pattern"),
    (["actors", "A", "frames"], "../../etc/passwd", "actors.A.frames",
     "leaves the script's folder"),
    (["actors", "A", "head"], "A/../../x.csv", "actors.A.head", "leaves the script's folder"),
    (["actors", "A", "frames"], "A/body_{frame.__class__}.ply", "actors.A.frames",
     "may only use {frame}"),
    (["actors", "A", "frames"], "A/body_{i:04d}.ply", "actors.A.frames",
     "may only use {frame}"),
    (["actors", "A", "frames"], "A/body_{fram:04d}.ply", "actors.A.frames",
     "did you mean 'frame'"),
    (["units"], "MM", "units", "did you mean 'mm'"),
    (["actors", "A", "frames"], "A/body_{frame:s}.ply", "actors.A.frames",
     "does not format an integer"),
    (["actors", "A", "frames"], "A/{frame}/body.ply", "actors.A.frames",
     "only the file name may vary"),
    (["actors", "A", "frames"], "A/body_}.ply", "actors.A.frames", "literal brace"),
    (["actors", "A", "bvh"], "A/motion.bvh", "actors.A.bvh", "cannot be combined with frames"),
    (["actors", "A", "heda"], "A/head.csv", "actors.A.heda", "did you mean 'head'"),
    (["actors", "B", "gaze"], [0, 1, 0], "actors.B.gaze", "no horizontal component"),
    (["actors", "B", "gaze"], [1, 0], "actors.B.gaze", "three numbers"),
    (["actors", "B", "eye_height"], 1.7, "actors.B.eye_height", "e.g. 1600"),
    (["actors", "B", "parts"], {"body": "B/x_{frame}.ply"}, "actors.B.parts.body",
     "another name"),
    (["actors", "B", "parts"], {"my sword": "B/x_{frame}.ply"}, "actors.B.parts.my sword",
     "letters, digits"),
    (["key", 0, "type"], "end&ned", "key[0].type", "did you mean 'end&end'"),
    (["key", 0, "type"], _DELETE, "key[0].type", "give one of end&start"),
    (["key", 0, "A"], [8, 4], "key[0].A", "reversed"),
    (["key", 0, "A"], [4, 4], "key[0].A", "is empty"),
    (["key", 0, "A"], [4.0, 8], "key[0].A[0]", "write 4"),
    (["key", 0, "A"], [-1, 8], "key[0].A[0]", "at least 0"),
    (["key", 0, "A"], [1, 2, 3], "key[0].A", "got 3 values"),
    (["key", 0, "B"], _DELETE, "key[0].B", "pairs a range of A with a range of B"),
    (["key", 1, "A"], [6, 14], "key[1].A", "start at 8 or later"),
    (["key", 1, "mode"], _DELETE, "key[1].mode", "\"always\", \"sometimes\" or \"never\""),
    (["key", 1, "mode"], "sometime", "key[1].mode", "did you mean 'sometimes'"),
    (["key", 0, "mode"], "nevr", "key[0].mode", "did you mean 'never'"),
    (["key", 0, "parts"], ["sword", "swrod"], "key[0].parts[1]", "did you mean 'sword'"),
    (["key", 0, "parts"], ["sword"], "key[0].parts", "[part of A, part of B]"),
    (["key", 0, "forbid"], [["body", "hand"]], "key[0].forbid[0][1]", "no part 'hand'"),
    (["key", 0, "forbid"], "body", "key[0].forbid", "array of [A part, B part] pairs"),
    (["key", 0, "tolerance"], {"frames": -1}, "key[0].tolerance.frames", "at least 0"),
    (["key", 0, "tolerance"], {"contact": -0.01}, "key[0].tolerance.contact", "at least 0"),
    (["key", 0, "tolerance"], {"frame": 1}, "key[0].tolerance.frame",
     "did you mean 'frames'"),
    (["key", 0, "visibility"], {"half_angle": 120}, "key[0].visibility.half_angle",
     "at most 90"),
    (["key", 0, "visibility"], {"frames": [0, 10]}, "key[0].visibility.frames",
     "stop <= 4"),
    (["key", 0, "visibility"], {"occlusion": "yes"}, "key[0].visibility.occlusion",
     "true or false"),
    (["key", 0, "visibility"], {"range": 0}, "key[0].visibility.range", "greater than 0"),
    (["key", 0, "visibility"], True, "key[0].visibility", "must be a table"),
    (["key", 0, "bounds"], {"L": [2.0, 0.3]}, "key[0].bounds.L", "write [0.3, 2]"),
    (["key", 0, "bounds"], {"theta_A": [-200, 0]}, "key[0].bounds.theta_A[0]",
     "[-180, 180]"),
    (["key", 0, "bounds"], {"l": [0, 1]}, "key[0].bounds.l", "did you mean 'L'"),
    (["key", 1, "name"], "attack-guard", "key[1].name", "must be unique"),
    (["key", 0, "name"], "a/b", "key[0].name", "file name"),
    (["key", 0, "nmae"], "x", "key[0].nmae", "did you mean 'name'"),
    (["key"], [], "key", "add at least one [[key]]"),
    (["key"], _DELETE, "key", "add at least one [[key]]"),
    (["key"], {"A": [0, 1]}, "key", "array of tables"),
    (["path", "delta"], 1.5, "path.delta", "at most 1"),
    (["path", "lamda"], 1.0, "path.lamda", "did you mean 'lambda'"),
    (["path", "v_k"], -1, "path.v_k", "at least 0"),
    (["path", "stretch"], 0.5, "path.stretch", "at least 1"),
    (["path", "stretch"], 9, "path.stretch", "at most 8"),
    (["path", "stretch"], "2", "path.stretch", "must be a number"),
]


def _three(**top):
    data = copy.deepcopy(GOOD)
    data["actors"]["C"] = {"frames": "C/body_{frame:04d}.ply", "parts": {"stick": "C/s_{frame}.ply"}}
    data["key"].append({"name": "ac", "between": ["A", "C"], "A": [20, 24], "C": [2, 7],
                        "type": "end&lateral", "parts": ["sword", "stick"],
                        "forbid": [["body", "body"], ["sword", "stick"]]})
    data["key"].append({"name": "cb", "between": ["C", "B"], "C": [9, 12], "B": [16, 20],
                        "type": "start&start", "shift": [-1, 2]})
    data.update(top)
    return data


THREE_BAD = [
    # the key's ranges are by actor name, and only of its two actors
    (["key", 2, "C"], _DELETE, "key[2].C", "pairs a range of A with a range of C"),
    (["key", 2, "B"], [0, 3], "key[2].B", "between = [\"A\", \"B\"]"),
    # time order holds per actor: C's keys ac [2, 7] then cb [9, 12]
    (["key", 3, "C"], [5, 9], "key[3].C", "starts before key[2].C = [2, 7] ends"),
    # B's last key is dodge [12, 15]; cb may start there
    (["key", 3, "B"], [14, 20], "key[3].B", "starts before key[1].B = [12, 15] ends"),
    (["key", 3, "shift"], [-2, 0], "key[3].shift", "slides B = [16, 20] into key[1].B"),
    (["key", 2, "parts"], ["sword", "sword"], "key[2].parts[1]", "actor C has no part 'sword'"),
    (["key", 2, "forbid"], [["stick", "body"]], "key[2].forbid[0][0]", "actor A has no part"),
    (["key", 2, "between"], ["A", "c"], "key[2].between[1]", "did you mean 'C'"),
    (["key", 2, "between"], "C", "key[2].between", "the key's two actors"),
]


@pytest.mark.parametrize("three, path, value, keypath, fix",
                         [(False, *b) for b in BAD] + [(True, *b) for b in THREE_BAD],
                         ids=[f"{'.'.join(map(str, b[0]))}={b[1]!r}"[:60] for b in BAD]
                         + [f"3:{'.'.join(map(str, b[0]))}={b[1]!r}"[:60] for b in THREE_BAD])
def test_bad_scripts_name_key_and_fix(three, path, value, keypath, fix):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScriptWarning)
        with pytest.raises(ScriptError) as info:
            _parse(_mutated(path, value, _three() if three else GOOD))
    message = str(info.value)
    assert message.startswith("edit.toml: "), message
    assert f"{keypath}:" in message or f"{keypath} " in message, message
    assert fix in message, message
    assert "\n" not in message


def test_mode_beside_another_type_is_ignored_with_a_warning():
    with pytest.warns(ScriptWarning, match=r"key\[0\]\.mode applies only"):
        s = _parse(_mutated(["key", 0, "mode"], "never"))
    assert s.keys[0].mode is None


def test_script_pickles():
    import pickle

    s = _parse(GOOD)
    assert pickle.loads(pickle.dumps(s)) == s


def test_range_errors_are_segment_errors_too():
    with pytest.raises(KeyRangeError) as info:
        _parse(_mutated(["key", 0, "A"], [8, 4]))
    assert isinstance(info.value, SegmentError) and isinstance(info.value, ScriptError)


def test_toml_syntax_error():
    with pytest.raises(ScriptError, match=r"edit.toml: is not valid TOML .*line 2"):
        _parse('fps = 25\nunits = "mm\n')


def test_not_a_table():
    with pytest.raises(ScriptError, match="must be a table"):
        _parse({"grid": 3, **{k: v for k, v in GOOD.items() if k != "grid"}})
    with pytest.raises(ScriptError, match="TOML text or a dict"):
        parse_script(42)


# ---------------------------------------------------------------------------------------
# load_script and the inputs
# ---------------------------------------------------------------------------------------


def _write_capture(root, n_a=16, n_b=16, *, sword_a=None):
    box = trimesh.creation.box(extents=(400.0, 1700.0, 300.0))
    for actor, n in (("A", n_a), ("B", n_b)):
        (root / actor).mkdir(parents=True, exist_ok=True)
        for k in range(n):
            box.export(root / actor / f"body_{k:04d}.ply")
        for k in range(sword_a if (actor == "A" and sword_a) else n):
            box.export(root / actor / f"sword_{k:04d}.ply")
    rows = "".join(f"{k},0,1600,0,1,0,0\n" for k in range(n_a))
    (root / "A/head.csv").write_text("frame,eye_x,eye_y,eye_z,gaze_x,gaze_y,gaze_z\n" + rows)


def _write_script(root, data=GOOD):
    import tomllib  # noqa: F401  (the writer below emits plain TOML)

    def value(v):
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f'"{k}" = {value(x)}' for k, x in v.items()) + " }"
        return repr(v)

    lines = []
    for k, v in data.items():
        if not isinstance(v, (dict, list)) or (isinstance(v, list) and k != "key"):
            lines.append(f"{k} = {value(v)}")
    for k, v in data.items():
        if k == "actors":
            for name, spec in v.items():
                lines.append(f"[actors.{name}]")
                lines += [f"{kk} = {value(vv)}" for kk, vv in spec.items()]
        elif k == "key":
            for entry in v:
                lines.append("[[key]]")
                lines += [f"{kk} = {value(vv)}" for kk, vv in entry.items()]
        elif isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f'"{kk}" = {value(vv)}' for kk, vv in v.items()]
    (root / "edit.toml").write_text("\n".join(lines) + "\n")
    return root / "edit.toml"


def test_load_script_checks_inputs(tmp_path):
    _write_capture(tmp_path)
    path = _write_script(tmp_path)
    s = load_script(path)
    assert s.capture_frames == {"A": 16, "B": 16}
    assert s.base_dir == str(tmp_path) and s.source == str(path)
    assert load_script(path, check_inputs=False).capture_frames is None
    from mhvcsp.timeline import Timeline
    assert Timeline.from_script(s).n_frames == 3 + 4 + 2 + 3 + 1


def test_key_beyond_capture(tmp_path):
    _write_capture(tmp_path, n_b=14)
    with pytest.raises(KeyRangeError, match=r"key\[1\]\.B = \[12, 15\] ends beyond .* 14 "
                                            r"frames .* use at most 14"):
        load_script(_write_script(tmp_path))


def test_part_counts_must_agree(tmp_path):
    _write_capture(tmp_path, sword_a=10)
    with pytest.raises(ScriptError, match=r"actors\.A\.parts\.sword has 10 frames but "
                                          r"actors\.A\.frames has 16"):
        load_script(_write_script(tmp_path))


def test_missing_inputs(tmp_path):
    _write_capture(tmp_path)
    os.remove(tmp_path / "A/head.csv")
    with pytest.raises(InputNotFoundError, match=r"actors\.A\.head file .* does not exist"):
        load_script(_write_script(tmp_path))
    with pytest.raises(InputNotFoundError, match="does not exist"):
        load_script(tmp_path / "nope.toml")
    with pytest.raises(InputNotFoundError, match="it is a folder"):
        load_script(tmp_path)
    _write_capture(tmp_path)
    data = _mutated(["actors", "B", "frames"], "C/body_{frame:04d}.ply")
    with pytest.raises(InputNotFoundError, match=r"actors\.B\.frames frame pattern"):
        load_script(_write_script(tmp_path, data))


def test_validate_command(tmp_path, capsys):
    from mhvcsp.cli import main

    _write_capture(tmp_path)
    assert main(["validate", str(_write_script(tmp_path))]) == 0
    out = capsys.readouterr().out
    assert "actor A: 16 frames, parts body, sword, head track" in out
    assert "key dodge: A 10..13, B 12..14, lateral&lateral (never)" in out
    os.remove(tmp_path / "B/body_0005.ply")
    assert main(["validate", str(tmp_path / "edit.toml")]) != 0
    assert "frame 5 is missing" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------
# fuzz: nothing but ScriptError, whatever the input
# ---------------------------------------------------------------------------------------

_NAMES = sorted({"fps", "units", "up", "grid", "voxel", "step_xy", "step_deg", "actors", "A",
                 "B", "frames", "parts", "head", "gaze", "eye_height", "key", "name", "type",
                 "mode", "forbid", "visibility", "half_angle", "range", "occlusion",
                 "tolerance", "contact", "bounds", "L", "theta_A", "theta_B", "path", "delta",
                 "lambda", "alpha", "v_k", "r_k", "sword", "body", "bvh"})
_scalars = (st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True)
            | st.text(max_size=12) | st.sampled_from(["*", "body", "sword", "end&end",
                                                       "lateral&lateral", "never", "mm", "y",
                                                       "A/x_{frame}.ply", "../x", "/abs"]))
_values = st.recursive(
    _scalars,
    lambda inner: st.lists(inner, max_size=4)
    | st.dictionaries(st.sampled_from(_NAMES) | st.text(max_size=6), inner, max_size=5),
    max_leaves=25,
)


def _paths(data, prefix=()):
    yield prefix
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _paths(v, prefix + (i,))


_ALL_PATHS = [p for p in _paths(GOOD) if p]


def _check_only_script_errors(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            s = _parse(data)
        except ScriptError as exc:
            assert str(exc).startswith("edit.toml")
        else:
            assert parse_script(s.to_dict(), base_dir=s.base_dir, source_name="edit.toml") == s


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_values)
def test_fuzz_random_documents(data):
    _check_only_script_errors(data)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(_ALL_PATHS), _values | st.just(_DELETE)),
                min_size=1, max_size=3))
def test_fuzz_mutations_of_a_good_script(mutations):
    data = copy.deepcopy(GOOD)
    for path, value in mutations:
        node = data
        try:
            for part in path[:-1]:
                node = node[part]
            if value is _DELETE:
                del node[path[-1]]
            else:
                node[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    _check_only_script_errors(data)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_fuzz_toml_text(text):
    _check_only_script_errors(text)


def test_numpy_is_not_needed_to_parse():
    # the validator works on plain TOML values only; numpy scalars are a caller's mistake
    with pytest.raises(ScriptError, match="must be a number"):
        _parse(_mutated(["grid", "voxel"], np.array([0.01])))


# ---------------------------------------------------------------------------------------
# multi-party scripts: any number of actors, keys between two of them (issue 18)
# ---------------------------------------------------------------------------------------

def test_three_actors_keys_between_named_actors():
    s = _parse(_three())
    assert s.actor_names == ("A", "B", "C") and s.anchor == "A" and not s.is_pair
    ag, dodge, ac, cb = s.keys
    assert ag.between == ("A", "B") and dodge.between == ("A", "B")
    assert ac.between == ("A", "C") and (ac.A, ac.B) == ((20, 24), (2, 7))
    assert ac.range("A") == (20, 24) and ac.range("C") == (2, 7)
    assert ac.parts == ("sword", "stick") and ac.forbid == (("body", "body"), ("sword", "stick"))
    assert cb.between == ("C", "B") and cb.range("C") == (9, 12) and cb.range("B") == (16, 20)
    assert cb.shift == (-1, 2)
    assert [k.name for k in s.keys_of("C")] == ["ac", "cb"]
    with pytest.raises(KeyError, match="between A and C, not B"):
        ac.range("B")
    # the round trip keeps between and the ranges by actor name
    again = parse_script(s.to_dict(), base_dir=s.base_dir, source_name=s.source)
    assert again == s


def test_a_classic_script_is_a_pair_and_writes_no_between():
    s = _parse(GOOD)
    assert s.is_pair and s.anchor == "A" and all(k.between == ("A", "B") for k in s.keys)
    d = s.to_dict()
    assert "anchor" not in d and all("between" not in k for k in d["key"])


def test_anchor_is_any_actor():
    assert _parse(_three(anchor="C")).anchor == "C"
    with pytest.raises(ScriptError, match=r"edit.toml: anchor: 'D' is not one of 'A', 'B', 'C'"):
        _parse(_three(anchor="D"))



def test_an_actor_must_be_connected_to_the_anchor():
    data = _three()
    data["actors"]["D"] = {"frames": "D/body_{frame:04d}.ply"}
    data["actors"]["E"] = {"frames": "E/body_{frame:04d}.ply"}
    with pytest.raises(ScriptError, match=r"actors\.D: is in no key segment.*between = "
                                          r"\[\"A\", \"D\"\]"):
        _parse(data)
    data["key"].append({"name": "de", "between": ["D", "E"], "D": [0, 4], "E": [0, 4],
                        "type": "end&end"})
    with pytest.raises(ScriptError, match=r"actors\.D: is not connected to the anchor A by key "
                                          r"segments \(its keys de meet only E\)"):
        _parse(data)
    # anchored at D, A B C are the ones cut off
    with pytest.raises(ScriptError, match=r"actors\.A: is not connected to the anchor D"):
        _parse({**data, "anchor": "D"})


def test_without_actor_b_the_default_between_is_refused():
    data = _three()
    data["actors"].pop("B")
    data["key"] = [data["key"][2]]
    s = _parse(data)
    assert s.actor_names == ("A", "C") and not s.is_pair
    data["key"][0] = {k: v for k, v in data["key"][0].items() if k != "between"}
    with pytest.raises(ScriptError, match=r"key\[0\]\.between: is missing and the default "
                                          r"\[\"A\", \"B\"\] names no actor B; .*between = "
                                          r"\[\"A\", \"C\"\]"):
        _parse(data)
