"""Search one key segment and look at its solution group and at why poses fail.

    python examples/inspect_solution_group.py synth-demo/edit.toml attack-guard
"""
import sys

import numpy as np

from mhvcsp.geometry.placement import Pose
from mhvcsp.plan import key_problem, plan_edit
from mhvcsp.search import search

script, name = sys.argv[1], sys.argv[2]
plan = plan_edit(script)
index = plan.script.key(name).index
problem = key_problem(plan, index)             # MHVs of both actors and the constraints
for c in problem.constraints:
    print("constraint:", c.describe())
result = search(problem)
print("survivors:", ", ".join(f"{stage} {n}" for stage, n in result.survivors))
g = result.group
if len(g):
    print(f"{len(g)} solutions; L from {g.L.min():.3f} to {g.L.max():.3f} m, theta_A from "
          f"{g.theta_A.min():.0f} to {g.theta_A.max():.0f} deg")
    best = int(np.argmin(g.L))
    pose = Pose(g.x[best], g.y[best], g.phi[best])
    print("closest solution:", pose, "->", problem.explain(pose))
else:
    print("no solution:", result.explanation)
# a pose one metre further away fails, and the reference says why
c = problem.A.root
print("far pose:", problem.explain(Pose(c[0] + 3.0, c[1], 0.0)))
