"""Headless rendering (pyrender on OSMesa), image I/O and comparison (OpenImageIO)."""
