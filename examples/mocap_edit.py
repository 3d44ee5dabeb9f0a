"""An edit on real motion capture: a CMU clip against a mirrored, delayed copy of itself.

    python examples/mocap_edit.py [examples/mocap/edit.toml] [OUT]

Both actors are played by ``examples/mocap/01_01_hops.bvh`` (CMU subject 1, forward hops; see
examples/mocap/README.md for the acknowledgement), each with a 0.9 m sword in the right hand.
The key segment asks the swords to meet at its end (end&end) while the bodies never touch.
The script prints the skeleton, the solution group and how close the blade tips come in the
edited scene at the key's last frame; with OUT it also writes the result folder (render it
with ``mhvcsp render OUT``).
"""
import sys
from pathlib import Path

import numpy as np

from mhvcsp.inputs.bvh import part_capsules, read_bvh
from mhvcsp.edit import edit

here = Path(__file__).parent
script = Path(sys.argv[1]) if len(sys.argv) > 1 else here / "mocap" / "edit.toml"
out = sys.argv[2] if len(sys.argv) > 2 else None

result = edit(script, progress=lambda stage, done, total: None)
plan = result.plan
for name, spec in plan.script.actors.items():
    clip = read_bvh(spec.bvh.path)
    actor = plan.actors[name]
    print(f"actor {name}: {Path(spec.bvh.path).name}, {clip.n_frames} rows at {clip.fps:.0f} Hz "
          f"-> {actor.n_frames} frames at {plan.script.fps:g} fps, "
          f"{sum(~clip.skeleton.end)} joints, {len(actor.parts['body'][0].faces)} triangles"
          f"{', mirrored' if spec.bvh.mirror else ''}"
          f"{f', delayed {spec.bvh.delay} frames' if spec.bvh.delay else ''}")

for key, search, pose in zip(plan.script.keys, result.searches, result.choice.poses):
    print(f"{key.name} ({key.type}, parts {key.parts}): {len(search.group)} solutions; chosen "
          f"x={pose[0]:.3f} m, y={pose[1]:.3f} m, phi={pose[2]:.0f} deg")
    seg = plan.timeline.keys[key.index]
    t = seg.start + seg.length - 1
    blades = {}
    for a in ("A", "B"):
        k = int(plan.timeline.source[a][t])
        cap = part_capsules(plan.actors[a].parts["sword"], k)[0]
        T = result.transforms[a][t]
        blades[a] = (np.linspace(cap[0:3], cap[3:6], 200) @ T[:3, :3].T + T[:3, 3], cap[6])
    (pa, ra), (pb, rb) = blades["A"], blades["B"]
    gap = np.min(np.linalg.norm(pa[:, None] - pb[None], axis=2)) - ra - rb
    print(f"  at timeline frame {t}, the key's last, the blade surfaces are "
          f"{max(gap, 0) * 1000:.0f} mm apart" + (" (they touch)" if gap <= 0.01 else ""))

if out:
    print("written to", result.write(out))
