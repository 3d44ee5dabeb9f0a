"""The done-when figures of issue 18 on a three-actor synthetic capture, without the scene
choice's two stages that do not scale yet (the fidelity filter, the off-grid chain).

For `mhvcsp synth --actors 3` data: one search per key (as `mhvcsp edit`), whether each group
holds the truth; the choice of the tree keys alone (`choose_scene` without the key that closes
the cycle: every placed actor on the grid), each placed actor's distance to its true placement;
the cycle key's composed pose against its group and its truth; and `check_scene` (every pair,
every timeline frame) at the chosen edits carried rigidly and at the true edits.

    mhvcsp synth --actors 3 --size demo --seed 5 --out /tmp/g5
    PYTHONPATH=. .venv/bin/python benchmarks/bench_scene_truth.py /tmp/g5
"""
import json
import sys
import time
import numpy as np
from mhvcsp.plan import plan_edit
from mhvcsp.edit import search_keys
from mhvcsp.scene import scene_keys, check_scene
from mhvcsp.choice.scene import choose_scene
from mhvcsp.geometry.rigid import apply_edit, compose_edits, invert_edit, wrap_deg, transform_4x4

data = sys.argv[1]
t0 = time.process_time()
plan = plan_edit(f"{data}/edit.toml")
searches, problems = search_keys(plan, workers=2)
print("search cpu (main)", round(time.process_time() - t0, 1), flush=True)
truth = json.load(open(f"{data}/ground_truth.json"))
step, sdeg = plan.script.grid.step_xy, plan.script.grid.step_deg
for s, t in zip(searches, truth["key"]):
    g = s.group
    gd = np.hypot(g.x - t["x"], g.y - t["y"])
    gphi = np.abs((g.phi - t["phi"] + 180) % 360 - 180)
    near = (gd <= step * np.sqrt(2) + 1e-9) & (gphi <= sdeg + 1e-9)
    print("key", s.name, t["between"], "solutions", len(g), "truth_in_group", bool(near.any()),
          "x-extent m", round(float(g.x.max() - g.x.min()), 3), round(float(g.y.max() - g.y.min()), 3), flush=True)
keys = scene_keys(plan, problems, searches)
closing = set(keys[-1].between)    # the pair of the last key closes the cycle (synth --actors 3)
tree_keys = [k for k in keys if set(k.between) != closing]
c = choose_scene(tree_keys, plan.script.actor_names, anchor="A", lam=float(plan.script.path.lam),
                 step_xy=float(step), step_deg=float(sdeg))
print("tree", c.parent, "on_grid", c.on_grid)
edits = {"A": np.zeros(3)}   # per actor the edit of its first placing key (rigid carry below)
for a in ("B", "C"):
    for n, i in enumerate(c.placing[a]):
        e = c.edit(a, i)
        edits.setdefault(a, e)
        want = np.asarray(truth["edits"][a]["edit"])
        vol = problems[i].A if keys[i].between[0] == a else problems[i].B
        root = np.asarray(vol.root)[:2]
        err = np.hypot(*(apply_edit(e, root) - apply_edit(want, root)))
        r, t = c.poses[i], truth["key"][i]
        print("placed", a, "by", keys[i].name, "error_mm", round(err * 1000, 1), "error_deg",
              round(abs(float(wrap_deg(e[0] - want[0]))), 3), "| chosen pose vs truth mm",
              round(1000 * np.hypot(r[0] - t["x"], r[1] - t["y"]), 1))
# the keys closing the cycle: their poses composed from the tree's edits, against group and truth
for i, k in enumerate(keys):
    if set(k.between) != closing:
        continue
    s, t = searches[i], truth["key"][i]
    p, q = k.between
    rel = compose_edits(invert_edit(edits[p]), edits[q])
    xy = apply_edit(rel, np.asarray(k.roots[1])[:2])
    phi = rel[0] % 360
    g = s.group
    d = np.sqrt(((g.x - xy[0]) / step) ** 2 + ((g.y - xy[1]) / step) ** 2
                + (((g.phi - phi + 180) % 360 - 180) / sdeg) ** 2)
    print("cycle key", k.name, "composed vs nearest solution grid steps", round(float(d.min()), 2),
          "composed vs truth mm", round(1000 * np.hypot(xy[0] - t["x"], xy[1] - t["y"]), 1),
          "deg", round(abs((phi - t["phi"] + 180) % 360 - 180), 3))
tl = plan.timeline
transforms = {a: np.repeat(transform_4x4(edits[a])[None], tl.n_frames, axis=0) for a in edits}
chk = check_scene(plan, transforms, workers=2)
print("overlap summary (rigid carry, tree edits)", chk["summary"])
for n, v in chk["pairs"].items():
    print("pair", n, "worst_cm3", round(v["worst_m3"] * 1e6, 2), "frames_overlapping", v["frames_overlapping"])
true_tf = {a: np.repeat(np.asarray(truth["edits"][a]["matrix"])[None], tl.n_frames, axis=0) for a in edits}
chk = check_scene(plan, true_tf, workers=2)
print("overlap at the truth", chk["summary"])
for n, v in chk["pairs"].items():
    print("pair", n, "worst_cm3", round(v["worst_m3"] * 1e6, 2), "frames_overlapping", v["frames_overlapping"])
