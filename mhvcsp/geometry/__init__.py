"""Geometry: rigid ground-plane edits, the placement of B, and ray queries.

- `rigid`: edits ``(phi, tx, ty)``, the one `rotation_2d` and `signed_angle_deg`;
- `columnmap`: the compiled column map behind `placement.place_columns`;
- `placement`: poses, `place_mhv` (the one placement of an MHV on the voxel grid), points,
  directions, placed surfaces and the relative placement ``(L, theta_A, theta_B)``;
- `rays`: Embree ray queries on labelled surfaces (visibility cones, contact).

Nothing is imported here: ``import mhvcsp.geometry.placement`` loads only what it needs.
"""
