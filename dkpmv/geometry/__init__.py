"""Pure NumPy/SciPy geometry: transforms, cameras and projection, epipolar geometry,
triangulation (DLT), Umeyama, RANSAC helpers, farthest point sampling, square crop windows
and the binary cell codes of crop locations. Never imports torch, nor anything of dkpmv
outside this package (tests/test_layering.py).

Conventions (DESIGN.md §3): millimetres and pixels; 4x4 homogeneous transforms named
``T_a_b`` (maps frame-b coordinates into frame a); OpenCV cameras; pixel centres at
integer coordinates.
"""
