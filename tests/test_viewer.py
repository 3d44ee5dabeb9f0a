"""The browser viewer (`mhvcsp view`) and the glb scene (`mhvcsp edit --gltf`) of a small run.

The browser tests load the page in Debian's chromium (headless, SwiftShader WebGL) and compare
screenshots with tests/golden/viewer_*.png. SwiftShader's output was identical between runs
here; the tolerances absorb another build's rounding and font hinting: a pixel fails above
8/255 per channel, up to 1 % of the pixels may fail (silhouettes, text), none by more than 0.6
except in the golden with the panels, where text may move by a pixel (3 %, no hard limit).
The ghost of a picked pose is checked on its own, in the scene without the panels: the pixels it
changes must overlap those it changes in the golden by an intersection over union above 0.95
(10 degrees off gave 0.867).
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from mhvcsp.cli import main

from browser_helpers import CHROMIUM, Browser, element, text_of
from render.gltf import meshopt_available
from render_helpers import GOLDEN, check_golden
from scenes import write_reach_scene

meshopt = pytest.mark.skipif(not meshopt_available(),
                             reason="the meshoptimizer package is not installed (pip install -e '.[viewer]')")
SCENE_TOLERANCE = dict(fail=8 / 255, failpercent=1.0, hardfail=0.6)
UI_TOLERANCE = dict(fail=8 / 255, failpercent=3.0, hardfail=1.0)
GHOST_IOU = 0.95  # pixels the ghost changes, against those it changes in the golden
TRUTH_DX = {"reach0": 0.04, "reach1": 0.30}  # the made-up truth: metres beside the chosen pose


@pytest.fixture(scope="module")
def reach_run(tmp_path_factory):
    """A finished edit of the reach scene (30 frames, 2 key segments) with its glb and a truth."""
    root = tmp_path_factory.mktemp("view")
    script = write_reach_scene(root / "data")
    out = root / "run"
    assert main(["-q", "edit", str(script), "--out", str(out), "--workers", "1", "--gltf"]) == 0
    result = json.loads((out / "result.json").read_text())
    # a made-up truth two grid steps from the chosen pose, to show the marker, and in reach1
    # 0.3 m off, where the hands do not touch (`mhvcsp explain` says interaction fails)
    truth = [{**{k: v for k, v in key["chosen"].items() if k in ("x", "y", "phi", "L", "theta_A", "theta_B")},
              "name": key["name"], "x": key["chosen"]["x"] + TRUTH_DX[key["name"]]} for key in result["key"]]
    (script.parent / "ground_truth.json").write_text(json.dumps({"key": truth}))
    return out


@pytest.fixture(scope="module")
def viewer(reach_run):
    assert main(["-q", "view", str(reach_run)]) == 0
    return reach_run / "viewer"


def _glb(path):
    data = path.read_bytes()
    magic, version, total = struct.unpack("<III", data[:12])
    assert (magic, version, total) == (0x46546C67, 2, len(data))
    n = struct.unpack("<I", data[12:16])[0]
    return json.loads(data[20:20 + n]), data[28 + n:]


def _positions(gltf, binary, mesh: int, decode) -> np.ndarray:
    """(n, 3) metres of a mesh's POSITION, de-quantised by its node's matrix."""
    prim = gltf["meshes"][mesh]["primitives"][0]
    acc = gltf["accessors"][prim["attributes"]["POSITION"]]
    view = gltf["bufferViews"][acc["bufferView"]]
    ext = view.get("extensions", {}).get("EXT_meshopt_compression")
    if ext:
        raw = decode(binary[ext["byteOffset"]:ext["byteOffset"] + ext["byteLength"]], ext["count"], ext["byteStride"])
    else:
        raw = binary[view["byteOffset"]:view["byteOffset"] + view["byteLength"]]
    q = np.frombuffer(bytes(raw), dtype=np.uint16).reshape(acc["count"], 4)[:, :3].astype(float)
    node = next(nd for nd in gltf["nodes"] if nd.get("mesh") == mesh)
    m = np.asarray(node["matrix"]).reshape(4, 4).T
    return q @ m[:3, :3].T + m[:3, 3]


def test_glb_has_one_node_per_actor_and_frame(reach_run):
    gltf, _ = _glb(reach_run / "scene.glb")  # mhvcsp edit --gltf: one file, no meshopt
    timeline = json.loads((reach_run / "timeline.json").read_text())["frames"]
    n = len(timeline)
    root = gltf["nodes"][0]
    assert root["name"] == "mhvcsp" and len(root["children"]) == 2 * n
    names = [gltf["nodes"][i]["name"] for i in root["children"]]
    assert names == [f"{a}_{t:04d}" for a in "AB" for t in range(n)]
    sources = {(a, f[a]["source"]) for f in timeline for a in "AB"}
    assert len(gltf["meshes"]) == len(sources)  # a source frame shown twice is stored once
    assert gltf["extensionsRequired"] == ["KHR_mesh_quantization"]
    assert len(gltf["animations"][0]["channels"]) == 2 * n
    frame = gltf["nodes"][root["children"][n + 10]]
    assert frame["extras"] == {"actor": "B", "frame": 10, "source": timeline[10]["B"]["source"]}
    assert "NORMAL" in gltf["meshes"][0]["primitives"][0]["attributes"]


@meshopt
def test_viewer_pieces_cover_the_timeline(viewer, reach_run):
    data = json.loads((viewer / "viewer.json").read_text())
    chunks = data["glb"]["chunks"]
    assert [c["file"] for c in chunks] == ["scene-000.glb", "scene-001.glb"]  # 30 frames, 16 a piece
    names = []
    for c in chunks:
        gltf, _ = _glb(viewer / c["file"])
        assert "EXT_meshopt_compression" in gltf["extensionsRequired"]
        assert "NORMAL" not in gltf["meshes"][0]["primitives"][0]["attributes"]
        names += [gltf["nodes"][i]["name"] for i in gltf["nodes"][0]["children"]]
    n = data["frames"]
    assert sorted(names) == sorted(f"{a}_{t:04d}" for a in "AB" for t in range(n))


@meshopt
def test_compressed_positions_decode_to_the_capture(viewer, reach_run):
    """The meshopt-coded, quantised positions against the mesh read straight from the PLY."""
    import meshoptimizer
    import trimesh

    gltf, binary = _glb(viewer / "scene-001.glb")
    run = json.loads((reach_run / "result.json").read_text())
    folder = Path(run["script"]).parent

    def decode(buf, count, stride):
        return meshoptimizer.decode_vertex_buffer(count, stride, bytes(buf)).tobytes()

    mesh = [i for i, m in enumerate(gltf["meshes"]) if m["name"].startswith("B_source_")][5]
    k = int(gltf["meshes"][mesh]["name"][-4:])
    got = _positions(gltf, binary, mesh, decode)
    body = trimesh.load(folder / "B" / f"body_{k:04d}.ply", process=False)
    hand = trimesh.load(folder / "B" / f"hand_{k:04d}.ply", process=False)
    want = np.concatenate([body.vertices, hand.vertices])
    step = np.asarray(next(nd for nd in gltf["nodes"] if nd.get("mesh") == mesh)["matrix"])[0]
    # the vertices are reordered for the decoder: compare as sets, within half a step
    from scipy.spatial import cKDTree

    d, _ = cKDTree(want).query(got)
    assert len(got) == len(want) and d.max() <= 0.5 * step * np.sqrt(3) + 1e-9


def test_gltf_of_edit_opens_in_trimesh_at_the_edited_place(reach_run):
    import trimesh

    scene = trimesh.load(reach_run / "scene.glb")
    timeline = json.loads((reach_run / "timeline.json").read_text())["frames"]
    t = 20
    m, geom = scene.graph.get(f"B_{t:04d}/mesh")
    moved = trimesh.transform_points(scene.geometry[geom].vertices, m)
    y_up = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], float)
    src = timeline[t]["B"]["source"]
    folder = Path(json.loads((reach_run / "result.json").read_text())["script"]).parent
    body = trimesh.load(folder / "B" / f"body_{src:04d}.ply", process=False)
    want = trimesh.transform_points(body.vertices, np.array(timeline[t]["B"]["transform"])) @ y_up.T
    lo, hi = moved.min(axis=0), moved.max(axis=0)
    assert np.all(want.min(axis=0) >= lo - 1e-3) and np.all(want.max(axis=0) <= hi + 1e-3)


def test_viewer_json_holds_the_solution_groups(viewer, reach_run):
    data = json.loads((viewer / "viewer.json").read_text())
    result = json.loads((reach_run / "result.json").read_text())
    assert data["frames"] == result["frames"] and data["actors"] == ["A", "B"]
    for key, entry in zip(data["keys"], result["key"]):
        assert key["name"] == entry["name"]
        assert key["solutions"]["count"] == entry["solutions"]
        assert key["chosen"]["x"] == pytest.approx(entry["chosen"]["x"])
        assert key["truth"]["x"] == pytest.approx(entry["chosen"]["x"] + TRUTH_DX[key["name"]])
        assert [key["start"], key["stop"]] == entry["frames"]["timeline"]
    for name in ("index.html", "viewer.js", "viewer.css", "three/LICENSE", "three/build/three.module.js",
                 "three/examples/jsm/libs/meshopt_decoder.module.js"):
        assert (viewer / name).is_file(), name


def _csv_poses(path) -> np.ndarray:
    import csv

    with open(path, newline="") as fh:
        return np.array([[float(r["x"]), float(r["y"]), float(r["phi"])] for r in csv.DictReader(fh)])


def _explain_cli(capsys, command: str) -> str:
    """What the ``mhvcsp explain ...`` command line prints, run in this process."""
    import shlex

    args = shlex.split(command)
    assert args[:2] == ["mhvcsp", "explain"], command
    capsys.readouterr()
    assert main(args[1:]) == 0
    return capsys.readouterr().out.rstrip("\n")


def test_viewer_json_holds_the_equally_good_poses(viewer, reach_run):
    data = json.loads((viewer / "viewer.json").read_text())
    result = json.loads((reach_run / "result.json").read_text())
    families = {f["name"]: f for f in result["choice"]["family"]}
    assert data["equally_good"]["solutions"] == result["choice"]["equally_good"]["solutions"]
    for key in data["keys"]:
        fam, want = key["family"], families[key["name"]]
        assert fam["index"] == want["rows"] and fam["count"] == want["poses"] == len(want["rows"])
        assert fam["margin"] == pytest.approx(want["margin"])
        poses = _csv_poses(reach_run / "solutions" / f"{key['name']}.csv")
        got = np.column_stack([fam["x"], fam["y"], fam["phi"]])
        assert np.abs(got - poses[want["rows"]]).max() < 1e-4
        assert key["chosen_index"] in fam["index"]  # the chosen chain is one of them
        # the exact coordinates the page writes into a picked pose's command
        assert sorted(set(poses[:, 0])) == key["grid"]["x"] and sorted(set(poses[:, 2])) == key["grid"]["phi"]


def test_viewer_json_explains_the_chosen_pose_and_the_truth(viewer, reach_run, capsys):
    data = json.loads((viewer / "viewer.json").read_text())
    result = json.loads((reach_run / "result.json").read_text())
    script = result["script"]
    for key, entry in zip(data["keys"], result["key"]):
        name = key["name"]
        poses = _csv_poses(reach_run / "solutions" / f"{name}.csv")
        ex = key["explain"]
        assert ex["command"] == f"mhvcsp explain {script} --key {name} --pose=X,Y,PHI --run {reach_run}"
        truth, chosen = ex["poses"]
        assert (truth["what"], chosen["what"]) == ("ground truth", "chosen")
        assert chosen["same_as"] == f"mhvcsp explain {script} --key {name} --chosen --run {reach_run}"
        # the chosen pose is a row of the group: every constraint holds there
        e = chosen["explanation"]
        assert e["holds"] and e["in_group"] and e["nearest"]["steps"] == 0
        assert [c["constraint"] for c in e["constraints"]] == ["interaction", "fidelity"]
        assert chosen["pose"] == {k: entry["chosen"][k] for k in ("x", "y", "phi")}
        # the truth holds exactly where the group has it (checked against the CSV)
        t = truth["explanation"]
        p = truth["pose"]
        in_csv = bool(np.any(np.abs(poses - [p["x"], p["y"], p["phi"]]).max(axis=1) < 1e-9))
        assert t["holds"] == in_csv == (TRUTH_DX[name] < 0.1)
        assert t["pose"]["x"] == pytest.approx(entry["chosen"]["x"] + TRUTH_DX[name])
        assert "seconds" not in t  # the same file on every build
    # 0.3 m off, the hands are far from touching: interaction fails, saying by how much
    t = data["keys"][1]["explain"]["poses"][0]
    assert t["explanation"]["failing"] == ["interaction"]
    reason = t["explanation"]["constraints"][0]["reason"]
    assert "no contact" in reason and "beyond e_c" in reason
    assert t["explanation"]["nearest"]["steps"] > 0
    # the commands given reproduce the text shown: --truth exactly, --pose=X,Y,PHI but for the
    # pose's source
    assert _explain_cli(capsys, t["same_as"]) == t["text"]
    assert _explain_cli(capsys, t["command"]) == t["text"].replace("(ground truth;", "(given;", 1)
    assert t["text"].startswith("key reach1: B at") and "interaction  FAILS" in t["text"]


def test_viewer_without_explanations_keeps_the_commands(reach_run, tmp_path):
    from render.viewer import build_viewer

    folder = build_viewer(reach_run, tmp_path / "viewer", explanations=False)
    data = json.loads((folder / "viewer.json").read_text())
    for key in data["keys"]:
        assert [p["what"] for p in key["explain"]["poses"]] == ["ground truth", "chosen"]
        assert all(p["explanation"] is None and p["text"] is None and "--pose=" in p["command"]
                   for p in key["explain"]["poses"])


def test_view_serve_prints_the_address_and_serves_the_folder(viewer):
    import signal
    import subprocess
    import sys
    import urllib.request

    proc = subprocess.Popen([sys.executable, "-m", "mhvcsp", "view", str(viewer), "--serve", "--port", "0"],
                            stdout=subprocess.PIPE, text=True, cwd=Path(__file__).parents[1])
    try:
        line = proc.stdout.readline()
        url = line.split(" at ")[1].split()[0]
        assert url.startswith("http://127.0.0.1:") and url.endswith("/index.html"), line
        with urllib.request.urlopen(url, timeout=10) as r:
            assert b"viewer.js" in r.read()
        with urllib.request.urlopen(url.replace("index.html", "viewer.json"), timeout=10) as r:
            assert json.loads(r.read())["frames"] == 30
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0


def test_view_of_a_missing_run_is_one_sentence(tmp_path, capsys):
    assert main(["view", str(tmp_path / "nope")]) != 0
    err = capsys.readouterr().err
    assert "nope" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


# -- in the browser ---------------------------------------------------------------------------

browser = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed "
                             "(apt-get install chromium, or make test as root)")


@pytest.fixture(scope="module")
def page(viewer):
    b = Browser(viewer)
    yield b
    b.close()


def _ok(status):
    assert status["state"] == "ready" and status["loaded"] == "all", status


@browser
@pytest.mark.browser
def test_orbit_and_first_person_match_the_goldens(page, request):
    img, status = page.capture("frame=12&camera=orbit&ui=0")
    _ok(status)
    check_golden(request, "viewer_orbit_12", img, **SCENE_TOLERANCE)
    img, status = page.capture("frame=12&camera=A&ui=0")
    _ok(status)
    check_golden(request, "viewer_first_person_A_12", img, **SCENE_TOLERANCE)


@browser
@pytest.mark.browser
def test_panels_with_a_picked_pose_match_the_golden(page, request, viewer):
    data = json.loads((viewer / "viewer.json").read_text())
    key = data["keys"][0]
    pose = key["solutions"]["index"][len(key["solutions"]["index"]) // 3]
    at = f"frame={key['stop'] - 1}&key={key['name']}"
    img, status = page.capture(f"{at}&pose={pose}", size=(640, 480))
    _ok(status)
    check_golden(request, "viewer_panels_ghost", img, **UI_TOLERANCE)
    # the ghost of B (green, translucent) is the difference the pose makes to the scene (without
    # the panels, whose picked-pose command names the run's folder); it must lie where the
    # golden's does (a placement 10 degrees off moves it enough to fail this, not the
    # whole-image comparison)
    from render.images import read_image, to_uint8

    ghost, status = page.capture(f"{at}&pose={pose}&ui=0", size=(640, 480))
    _ok(status)
    check_golden(request, "viewer_ghost", ghost, **SCENE_TOLERANCE)
    plain, status = page.capture(f"{at}&ui=0", size=(640, 480))
    _ok(status)
    diff = np.abs(ghost.astype(int) - plain.astype(int)).max(axis=2) > 16
    gold = to_uint8(read_image(GOLDEN / "viewer_ghost.png")[0][..., :3])
    gold_diff = np.abs(gold.astype(int) - plain.astype(int)).max(axis=2) > 16
    iou = (diff & gold_diff).sum() / max(1, (diff | gold_diff).sum())
    assert diff.mean() > 0.002 and iou > GHOST_IOU, f"ghost overlaps the golden's by IoU {iou:.3f}"
    # at the chosen pose the ghost covers B exactly: it tints B and nothing of the background
    chosen, status = page.capture(f"{at}&pose={key['chosen_index']}&ui=0", size=(640, 480))
    _ok(status)
    tint = np.abs(chosen.astype(int) - plain.astype(int)).max(axis=2) > 16
    background = plain.min(axis=2) > 235
    assert tint.mean() > 0.002 and (tint & background).sum() < 0.02 * tint.sum()


@browser
@pytest.mark.browser
def test_cloud_draws_the_equally_good_poses_and_the_panel_explains(page, viewer, capsys):
    """The family is drawn (the page's count of drawn points, and black pixels that hiding it
    with ``family=0`` takes away), the explanations of the chosen pose and the truth are shown
    as viewer.json has them, and a picked pose of the family gets the command that explains it."""
    import re

    data = json.loads((viewer / "viewer.json").read_text())
    key = data["keys"][1]
    row = key["family"]["index"][len(key["family"]["index"]) // 2]
    query = f"frame={key['stop'] - 1}&key={key['name']}&pose={row}&why=1"
    img, status, dom = page.capture(query, size=(640, 480), dom=True)
    _ok(status)
    drawn = json.loads(element(dom, "cloud")[0]["data-drawn"])
    assert drawn == {"key": key["name"], "group": len(key["solutions"]["index"]),
                     "family": key["family"]["count"], "chosen": 1, "truth": 1}
    off, status, dom_off = page.capture(query + "&family=0", size=(640, 480), dom=True)
    _ok(status)
    assert json.loads(element(dom_off, "cloud")[0]["data-drawn"])["family"] == 0
    # the family's pixels: black where hiding it shows the hue of the group (or white) instead
    black = img.max(axis=2) < 60
    changed = np.abs(img.astype(int) - off.astype(int)).max(axis=2) > 40
    assert (black & changed).sum() > 2 * key["family"]["count"], (black & changed).sum()
    # the explanations as computed when the viewer was written
    assert text_of(element(dom, "whysummary")[1]) == (
        f"explain {key['name']}: ground truth not a solution (interaction fails) · chosen a solution")
    assert "open" in element(dom, "why")[0]
    shown = re.findall(r'<div class="pose" data-what="([^"]*)" data-holds="([^"]*)"><pre>(.*?)</pre>'
                       r'<code>(.*?)</code></div>', dom, re.DOTALL)
    assert [(w, h, text_of(t), text_of(c)) for w, h, t, c in shown] == [
        (p["what"], str(p["explanation"]["holds"]).lower(), p["text"], p["command"])
        for p in key["explain"]["poses"]]
    # the picked pose: a solution, on an equally good chain, and its command explains it exactly
    assert text_of(element(dom, "pickinfo")[1]).startswith(f"row {row}: a solution, equally good; ")
    out = _explain_cli(capsys, text_of(element(dom, "pickcmd")[1]))
    assert "(given; grid pose" in out and "in the group" in out
    assert f"the pose is one of the {key['solutions']['count']:,} solutions" in out


@browser
@pytest.mark.browser
def test_scrubbing_and_naive_change_the_picture(page):
    a, sa = page.capture("frame=2&ui=0")
    b, sb = page.capture("frame=27&ui=0")
    c, sc = page.capture("frame=27&ui=0&naive=1&camera=B")
    d, sd = page.capture("frame=2&ui=0&scrub=27")  # the scrubber moved by its input event
    for s in (sa, sb, sc, sd):
        _ok(s)

    def changed(x, y):
        return (np.abs(x.astype(int) - y.astype(int)).max(axis=2) > 16).mean()

    assert changed(a, b) > 0.01 and changed(b, c) > 0.01 and changed(a, d) > 0.01
    assert changed(b, d) < 0.001  # scrubbing to 27 shows what opening frame 27 shows


@browser
@pytest.mark.browser
def test_page_reports_its_first_frame_and_no_error(page):
    report = page.first_report("frame=5&camera=orbit")
    assert report["state"] == "ready" and report["errors"] == "", report
    assert int(report["ms"]) > 0


def test_server_binds_loopback_and_serves_only_its_folder(tmp_path):
    """`mhvcsp view --serve`'s server: 127.0.0.1 by default, and no request reaches a file
    outside its folder (``..`` plain or encoded, absolute paths)."""
    import http.client
    import threading

    from render.viewer import serve

    site = tmp_path / "site"
    site.mkdir()
    (site / "index.html").write_text("<html>viewer</html>")
    (tmp_path / "secret.txt").write_text("outside the folder")
    server, url = serve(site)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        host, port = server.server_address[:2]
        assert host == "127.0.0.1" and url.startswith("http://127.0.0.1:")
        bad = ["/../secret.txt", "/%2e%2e/secret.txt", "/..%2fsecret.txt", "//../secret.txt",
               f"/{tmp_path / 'secret.txt'}", f"//{tmp_path / 'secret.txt'}", "/etc/passwd"]
        for path in ["/index.html", *bad]:
            conn = http.client.HTTPConnection(host, port, timeout=10)
            conn.request("GET", path)
            reply = conn.getresponse()
            body = reply.read().decode(errors="replace")
            conn.close()
            if path == "/index.html":
                assert reply.status == 200 and "viewer" in body
            else:
                assert "outside the folder" not in body and "root:" not in body, path
                assert reply.status == 404, (path, reply.status)
    finally:
        server.shutdown()
        server.server_close()
