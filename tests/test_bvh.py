"""BVH input: reader, forward kinematics by hand, capsule bodies, script keys, an edit end to end."""
from __future__ import annotations

import json
import math
import pickle
import warnings
from pathlib import Path

import numpy as np
import pytest

from mhvcsp.inputs import bvh
from mhvcsp.errors import ScriptError
from mhvcsp.inputs.script import load_script, parse_script

DATA = Path(__file__).resolve().parent / "data" / "mocap"   # real CMU clips, see README there
CLIPS = sorted(p.name for p in DATA.glob("*.bvh"))
EXAMPLE = DATA / "01_01_hops.bvh"
CMU = 0.0254 / 0.45


def _rx(a):
    c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _to_z_up(p):
    p = np.asarray(p, float)
    return np.array([p[0], -p[2], p[1]])


def _rows(path: Path):
    lines = path.read_text().splitlines()
    i = lines.index("MOTION")
    return lines[:i], [ln for ln in lines[i + 3:] if ln.strip()]


def _write_clip(path: Path, rows: slice, *, frames=None, newline="\n") -> Path:
    head, rows_ = _rows(EXAMPLE)
    rows_ = rows_[rows]
    n = len(rows_) if frames is None else frames
    text = newline.join(head + ["MOTION", f"Frames: {n}", "Frame Time: .0083333"] + rows_)
    path.write_bytes((text + newline).encode())
    return path


# ---------------------------------------------------------------------------------------
# reader
# ---------------------------------------------------------------------------------------


def test_the_real_clips_are_in_the_repository():
    assert CLIPS == ["01_01_hops.bvh", "01_03_ladder.bvh"]
    example = Path(__file__).resolve().parents[1] / "examples" / "mocap" / "01_01_hops.bvh"
    assert example.read_bytes() == EXAMPLE.read_bytes()


@pytest.mark.parametrize("name", CLIPS)
def test_reads_every_real_clip(name):
    path = DATA / name
    text = path.read_text()
    declared = int(text.split("Frames:")[1].split()[0])
    with warnings.catch_warnings():
        warnings.simplefilter("error", bvh.BvhWarning)
        clip = bvh.read_bvh(path)
    sk = clip.skeleton
    assert clip.n_frames == declared
    assert abs(clip.fps - 120.0) < 0.01
    assert sum(~sk.end) == text.count("JOINT") + text.count("ROOT")
    assert sum(sk.end) == text.count("End Site")
    assert sk.n_channels == clip.motion.shape[1] == 6 + 3 * (sum(~sk.end) - 1)
    assert sk.names[0] == "Hips" and sk.parents[0] == -1
    assert (sk.parents[1:] < np.arange(1, len(sk))).all()  # parents come first
    units, height = bvh.guess_units(clip)
    assert units == "cmu" and 1.3 < height < 2.0


def test_header_row_mismatch_and_crlf(tmp_path):
    for declared, expect in ((41, 40), (39, 40), (40, 40)):
        path = _write_clip(tmp_path / f"c{declared}.bvh", slice(0, 40), frames=declared,
                           newline="\r\n")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            clip = bvh.read_bvh(path)
        assert clip.n_frames == expect
        said = [str(w.message) for w in caught if issubclass(w.category, bvh.BvhWarning)]
        assert bool(said) == (declared != expect)
        if said:
            assert f"Frames: {declared}" in said[0] and "40 motion rows" in said[0]
    good = bvh.read_bvh(tmp_path / "c40.bvh")
    _, rows = _rows(EXAMPLE)
    np.testing.assert_array_equal(good.motion[7], np.array(rows[7].split(), float))


def test_truncated_last_row_is_dropped(tmp_path):
    path = _write_clip(tmp_path / "t.bvh", slice(0, 10))
    text = path.read_text().rstrip("\n")
    path.write_text(text[: text.rfind(" ", 0, len(text) - 20)] + "\n")
    with pytest.warns(bvh.BvhWarning, match="truncated"):
        clip = bvh.read_bvh(path)
    assert clip.n_frames == 9


def test_malformed_files_name_the_fix(tmp_path):
    path = _write_clip(tmp_path / "m.bvh", slice(0, 5))
    text = path.read_text()
    (tmp_path / "bad_channel.bvh").write_text(text.replace("Xrotation", "Xrotaton", 1))
    with pytest.raises(bvh.BvhError, match="unknown channel 'Xrotaton'.*did you mean"):
        bvh.read_bvh(tmp_path / "bad_channel.bvh")
    (tmp_path / "no_motion.bvh").write_text(text.split("MOTION")[0])
    with pytest.raises(bvh.BvhError, match="no MOTION"):
        bvh.read_bvh(tmp_path / "no_motion.bvh")
    rows = text.split("\n")
    rows[-3] = rows[-3] + " 1.0"
    (tmp_path / "long_row.bvh").write_text("\n".join(rows))
    with pytest.raises(bvh.BvhError, match="motion row 3 has 97 values"):
        bvh.read_bvh(tmp_path / "long_row.bvh")


# ---------------------------------------------------------------------------------------
# forward kinematics
# ---------------------------------------------------------------------------------------


def test_fk_matches_hand_computation():
    clip = bvh.read_bvh(EXAMPLE)
    sk = clip.skeleton
    f = 37
    row = clip.motion[f]
    motion = bvh.forward_kinematics(clip, [f], scale=CMU)
    # Hips: 6 channels Xposition Yposition Zposition Zrotation Yrotation Xrotation
    hips = row[0:3]
    r_hips = _rz(row[3]) @ _ry(row[4]) @ _rx(row[5])
    np.testing.assert_allclose(motion.positions[0, 0], _to_z_up(hips) * CMU, atol=1e-12)
    # LeftUpLeg = Hips + R_hips (0 + R_LHipJoint offset_LeftUpLeg), channels 6..8 of LHipJoint
    lhip, lup = sk.index("LHipJoint"), sk.index("LeftUpLeg")
    c = 6 + 3 * (lhip - 1)
    r_lhip = _rz(row[c]) @ _ry(row[c + 1]) @ _rx(row[c + 2])
    expect = hips + r_hips @ (sk.offsets[lhip] + r_lhip @ sk.offsets[lup])
    np.testing.assert_allclose(motion.positions[0, lup], _to_z_up(expect) * CMU, atol=1e-12)
    # and the knee, one level further
    knee = sk.index("LeftLeg")
    c2 = 6 + 3 * (lup - 1)
    r_lup = _rz(row[c2]) @ _ry(row[c2 + 1]) @ _rx(row[c2 + 2])
    expect_knee = expect + r_hips @ r_lhip @ r_lup @ sk.offsets[knee]
    np.testing.assert_allclose(motion.positions[0, knee], _to_z_up(expect_knee) * CMU,
                               atol=1e-12)


def test_any_channel_order_and_positions_last(tmp_path):
    text = """HIERARCHY
ROOT root
{
  OFFSET 0 0 0
  CHANNELS 6 Xrotation Zrotation Yrotation Zposition Xposition Yposition
  JOINT arm
  {
    OFFSET 0 2 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    End Site
    {
      OFFSET 1 0 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.04
10 20 30 3 1 2 40 50 60
"""
    (tmp_path / "toy.bvh").write_text(text)
    clip = bvh.read_bvh(tmp_path / "toy.bvh")
    assert clip.skeleton.names == ("root", "arm", "arm_End")
    m = bvh.forward_kinematics(clip, up="z")
    r0 = _rx(10) @ _rz(20) @ _ry(30)
    r1 = _ry(40) @ _rx(50) @ _rz(60)
    t = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(m.positions[0, 0], t)
    np.testing.assert_allclose(m.positions[0, 1], t + r0 @ [0, 2, 0])
    np.testing.assert_allclose(m.positions[0, 2], t + r0 @ [0, 2, 0] + r0 @ r1 @ [1, 0, 0])
    np.testing.assert_allclose(m.rotations[0, 2], r0 @ r1, atol=1e-12)


def test_resampling_hits_rows_and_interpolates_between():
    clip = bvh.read_bvh(EXAMPLE)
    at = bvh.resample_frames(clip.n_frames, 120.0, 25.0)
    assert at[0] == 0 and at[1] == pytest.approx(4.8) and at[-1] <= clip.n_frames - 1
    assert len(at) == math.floor((clip.n_frames - 1) / 120 * 25 + 1e-9) + 1
    rows = bvh.forward_kinematics(clip, [12.0, 13.0], scale=CMU)
    mid = bvh.forward_kinematics(clip, [12.5], scale=CMU)
    np.testing.assert_allclose(mid.positions[0, 0], rows.positions[:, 0].mean(axis=0))
    full = bvh.forward_kinematics(clip, scale=CMU)
    np.testing.assert_allclose(rows.positions[0], full.positions[12], atol=1e-12)
    # a slerped pose keeps every bone length
    lengths = np.linalg.norm(mid.positions[0, 1:] - mid.positions[0, mid.parents[1:]], axis=1)
    np.testing.assert_allclose(lengths, np.linalg.norm(mid.offsets[1:], axis=1), atol=1e-12)


def test_mirror_swaps_sides_and_keeps_the_start():
    m = bvh.bvh_motion(EXAMPLE, fps=25, units="cmu")
    mm = bvh.bvh_motion(EXAMPLE, fps=25, units="cmu", mirror=True)
    np.testing.assert_allclose(mm.positions[0, 0], m.positions[0, 0], atol=1e-12)

    def d(x, i, j):
        return np.linalg.norm(x.positions[:, i] - x.positions[:, j], axis=-1)

    np.testing.assert_allclose(d(mm, 0, 20), d(m, 0, 20), atol=1e-12)
    assert bvh.mirror_name("LeftHand") == "RightHand" and bvh.mirror_name("RThumb") == "LThumb"
    # the mirrored right hand lies on the other side of the plane than the original
    h = m.index("Head")
    g = m.rotations[0, h] @ [0, 0, 1]
    side = np.array([-g[1], g[0], 0.0])

    def rel(x, j):
        return (x.positions[:, j] - m.positions[0, 0]) @ side

    np.testing.assert_allclose(rel(mm, mm.index("RightHand")), -rel(m, m.index("LeftHand")),
                               atol=1e-9)
    # a reflection flips triangle winding; the mirrored body must still be wound outwards
    mirrored = bvh.bvh_actor("B", EXAMPLE, fps=25, units="cmu", mirror=True).parts["body"][7]
    plain = bvh.bvh_actor("A", EXAMPLE, fps=25, units="cmu").parts["body"][7]
    assert mirrored.volume == pytest.approx(plain.volume, rel=1e-9) and mirrored.volume > 0
    delayed = bvh.bvh_motion(EXAMPLE, fps=25, units="cmu", delay=5)
    assert len(delayed) == len(m) + 5
    np.testing.assert_array_equal(delayed.positions[:6], np.repeat(m.positions[:1], 6, 0))
    np.testing.assert_array_equal(delayed.positions[5:], m.positions)


# ---------------------------------------------------------------------------------------
# meshes and actors
# ---------------------------------------------------------------------------------------


def test_body_height_and_root_path_follow_the_skeleton():
    radius = 0.05
    actor = bvh.bvh_actor("A", EXAMPLE, fps=25, units="cmu", radius=radius,
                          props={"sword": bvh.Prop("RightHand", 0.9)})
    motion = bvh.bvh_motion(EXAMPLE, fps=25, units="cmu")
    body = actor.parts["body"]
    assert len(body) == len(motion) == actor.n_frames
    segs = bvh.body_segments(motion, radius=radius)
    hips_xy = motion.positions[:, 0, :2]
    roots = []
    for k in range(0, len(body), 12):
        mesh = body[k]
        assert 20_000 <= len(mesh.faces) <= 100_000 and mesh.volume > 0
        caps = bvh.BvhBody(motion, segs).capsules(k)
        top = np.maximum(caps[:, 2], caps[:, 5]) + caps[:, 6]
        low = np.minimum(caps[:, 2], caps[:, 5]) - caps[:, 6]
        z = mesh.vertices[:, 2]
        assert z.max() == pytest.approx(top.max(), abs=0.005)
        assert z.min() == pytest.approx(low.min(), abs=0.005)
        joints = motion.positions[k]
        assert (mesh.bounds[0] <= joints.min(axis=0)).all()
        assert (mesh.bounds[1] >= joints.max(axis=0)).all()
        # the surface centroid of concatenated capsules, in closed form: each capsule's
        # centroid is its midpoint, its area 2 pi r L + 4 pi r^2
        length = np.linalg.norm(caps[:, 3:6] - caps[:, 0:3], axis=1)
        area = 2 * np.pi * caps[:, 6] * length + 4 * np.pi * caps[:, 6] ** 2
        centre = ((caps[:, 0:2] + caps[:, 3:5]) / 2 * area[:, None]).sum(0) / area.sum()
        np.testing.assert_allclose(actor.root(k)[:2], centre, atol=0.003)
        roots.append(actor.root(k)[:2])
    roots = np.array(roots)
    hips = hips_xy[::12]
    assert np.abs(roots - hips).max() < 0.15
    assert np.linalg.norm(roots[-1] - roots[0]) > 0.5  # the actor hops forward
    # the sword leaves the right hand along the hand bone, 0.9 m long
    sword = actor.parts["sword"][20]
    hand = motion.positions[20, motion.index("RightHand")]
    tips = np.linalg.norm(sword.vertices - hand, axis=1)
    assert tips.min() < 0.02 and tips.max() == pytest.approx(0.9 + 0.016, abs=0.005)
    # head track: the eye is inside the head, the gaze unit
    eye = actor.head.eye
    head = motion.positions[:, motion.index("Head")]
    assert (np.linalg.norm(eye - head, axis=1) < 0.2).all()
    np.testing.assert_allclose(np.linalg.norm(actor.head.gaze, axis=1), 1.0)


def test_frames_are_lazy_cached_and_picklable():
    actor = bvh.bvh_actor("A", EXAMPLE, fps=25, units="cmu", cache_size=4)
    seq = actor.parts["body"]
    frames = seq.frames
    assert frames.builds == 0
    a, b = seq[3], seq[3]
    assert frames.builds == 1 and a is not b
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert seq.path(3) is None
    for k in range(10):
        seq[k]
    assert len(frames._cache) == 4
    copy = pickle.loads(pickle.dumps(seq))
    np.testing.assert_array_equal(copy[3].vertices, a.vertices)


def test_remesh_is_unstructured_and_closed():
    motion = bvh.bvh_motion(EXAMPLE, fps=25, units="cmu")
    body = bvh.BvhBody(motion, bvh.body_segments(motion, radius=0.05), remesh=True)
    m0, m1 = body(4), body(5)
    assert len(m0.vertices) != len(m1.vertices)
    assert m0.is_watertight and m0.volume > 0


# ---------------------------------------------------------------------------------------
# the edit script
# ---------------------------------------------------------------------------------------


def _script(tmp_path, actor_a: str, extra_b: str = "", key: str = "") -> Path:
    clip = _write_clip(tmp_path / "clip.bvh", slice(0, 240))
    text = f"""fps = 25
[grid]
voxel = 0.03
step_xy = 0.03
step_deg = 10.0
[actors.A]
{actor_a}
[actors.B]
bvh = "{clip.name}"
bvh_units = "cmu"
mirror = true
props = {{ sword = {{ joint = "RightHand", length = 0.9 }} }}
{extra_b}
[[key]]
{key or 'A = [20, 30]'}
B = [20, 30]
type = "end&end"
parts = ["sword", "sword"]
tolerance = {{ frames = 1 }}
"""
    path = tmp_path / "edit.toml"
    path.write_text(text)
    return path


SWORD = 'props = { sword = { joint = "RightHand", length = 0.9 } }'
A_BVH = 'bvh = "clip.bvh"\nbvh_units = "cmu"\ndelay = 3\nprops = { sword = { joint = "RightHand", length = 0.9 } }'


def test_script_keys_defaults_and_round_trip(tmp_path):
    script = load_script(_script(tmp_path, A_BVH))
    a = script.actors["A"]
    assert a.bvh is not None and a.head is None and list(a.parts) == ["body", "sword"]
    assert a.bvh.scale == pytest.approx(CMU) and a.bvh.delay == 3 and not a.bvh.mirror
    assert a.bvh.props["sword"].radius == 0.016 and a.bvh.props["sword"].axis is None
    assert script.actors["B"].bvh.mirror and script.actors["B"].bvh.gaze_axis == (0, 0, 1)
    # 240 rows at 120 Hz = 1.99 s -> 50 frames at 25 fps, + 3 held
    assert script.capture_frames == {"A": 53, "B": 50}
    again = parse_script(script.to_dict(), base_dir=script.base_dir)
    assert again.actors == script.actors


@pytest.mark.parametrize("actor_a, key, fix", [
    ('bvh = "clip.bvh"\nframes = "x/{frame}.ply"', "", "actors.A.bvh: cannot be combined with "
                                                      "frames"),
    ('bvh = "clip.bvh"\nbvh_units = "cmu"\nbvh_scale = 0.05', "", "keep one"),
    ('bvh = "clip.bvh"\nbvh_units = "cms"', "", "did you mean 'cm'"),
    ('frames = "x/{frame}.ply"\nmirror = true', "", "actors.A.mirror: applies only"),
    ('bvh = "clip.bvh"\nprops = { sword = { joint = "RightHnd", length = 0.9 } }', "",
     "did you mean 'RightHand'"),
    ('bvh = "clip.bvh"\nprops = { sword = { joint = "RightHand" } }', "",
     "props.sword.length: is missing"),
    ('bvh = "clip.bvh"\nstop = 300\n' + SWORD, "", "do not fit the 240 motion rows"),
    ('bvh = "../clip.bvh"', "", "leaves the script's folder"),
    ('bvh = "clip.bvh"\nbvh_units = "cmu"\n' + SWORD, "A = [20, 60]", "ends beyond the capture"),
])
def test_script_errors_name_key_and_fix(tmp_path, actor_a, key, fix):
    with pytest.raises(ScriptError, match=None) as info:
        load_script(_script(tmp_path, actor_a, key=key))
    assert fix in str(info.value), str(info.value)
    assert "\n" not in str(info.value)


def test_edit_on_bvh_input_runs_end_to_end(tmp_path):
    from mhvcsp.cli import main

    path = _script(tmp_path, A_BVH)
    out = tmp_path / "out"
    assert main(["-q", "edit", str(path), "--out", str(out), "--workers", "1"]) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["key"][0]["solutions"] > 0
    timeline = json.loads((out / "timeline.json").read_text())
    assert len(timeline["frames"]) == result["frames"]


@pytest.mark.slow
def test_mocap_example_runs_and_the_blades_touch(tmp_path):
    import subprocess
    import sys

    example = Path(__file__).resolve().parents[1] / "examples" / "mocap_edit.py"
    proc = subprocess.run([sys.executable, str(example)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "mirrored, delayed 10 frames" in proc.stdout
    assert "(they touch)" in proc.stdout, proc.stdout
