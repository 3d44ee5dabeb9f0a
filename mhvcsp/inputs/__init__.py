"""Layer 1, inputs: reading what the user gives, converted once to metres, z up.

Modules, each importing only the ones before it:

- `ply`: a fast reader of binary triangle PLY files;
- `sequence`: lazy, cached mesh sequences, head tracks, actors, frame files, unit conversion;
- `capsules`: capsule signed distances and their meshes (BVH bodies and the synthetic humanoid);
- `bvh`: motion capture (BVH) clips posed as capsule bodies;
- `script`: the edit script, parsed and validated (`EditScript`, `PathOptions`, ...);
- `actors`: `load_actor`, the actors of a script (mesh files or a BVH clip).

Nothing is imported here: ``import mhvcsp.inputs.script`` loads only what it needs.
"""
