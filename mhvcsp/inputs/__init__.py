"""Reading what the user gives: meshes, motion capture, edit scripts (layer 1)."""
