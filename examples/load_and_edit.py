"""Load an edit script, run the whole edit in memory, and write the result folder.

    mhvcsp synth --out synth-demo          # once: the synthetic two-actor capture
    python examples/load_and_edit.py synth-demo/edit.toml run
"""
import sys

from mhvcsp.cache import Cache
from mhvcsp.edit import edit

script, out = sys.argv[1], sys.argv[2]
result = edit(script, cache=Cache(f"{out}/cache"), progress=lambda stage, done, total: None)
for search, pose in zip(result.searches, result.choice.poses):
    print(f"{search.name}: {len(search.group)} solutions, chosen x={pose[0]:.3f} m, "
          f"y={pose[1]:.3f} m, phi={pose[2]:.0f} deg")
print("written to", result.write(out))
