"""DKPMV: multi-view RGB 6D pose estimation for textureless industrial parts.

Dense keypoints (KeypointNet-SAT) from several calibrated views, fused by a three-stage
geometric solver. ``dkpmv.geometry`` and ``dkpmv.pose`` depend on NumPy/SciPy only.
"""

__version__ = "0.1.0"
