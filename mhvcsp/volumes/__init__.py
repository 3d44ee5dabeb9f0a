"""Volumes: the captures as voxels over time.

- `voxel`: exact solid voxelisation of frame meshes (leaky, unstructured meshes included);
- `lut`: the compiled lookup-table kernels that unite voxel sets;
- `mhv`: augmented Motion History Volumes (METHOD.md section 2) and the actors' volumes of a
  key segment;
- `surface`: the labelled boundary of an MHV (start / end / lateral; METHOD.md section 3).

Nothing is imported here: ``import mhvcsp.volumes.mhv`` loads only what it needs.
"""
