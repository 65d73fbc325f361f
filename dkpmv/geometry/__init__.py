"""Pure NumPy/SciPy geometry: transforms, cameras, epipolar geometry, triangulation,
Umeyama, RANSAC helpers and farthest point sampling. Never imports torch.

Conventions (DESIGN.md §3): millimetres and pixels; 4x4 homogeneous transforms named
``T_a_b`` (maps frame-b coordinates into frame a); OpenCV cameras; pixel centres at
integer coordinates.
"""
