"""Object catalogue: the seven ROBI parts with meshes (real ROBI files or procedural CAD),
BOP symmetries, SAT canonicalisation and FPS keypoints.

    from dkpmv.objects import OBJECT_NAMES, get_object, ObjectModel
    gear = get_object("gear")           # or get_object("Gear", models_root="/data/robi/models")
    kp = gear.keypoints(256)            # (256, 3) mm, object frame
    G = gear.symmetry_transforms()      # (M, 4, 4), identity first
"""

from dkpmv.objects.catalog import OBJECT_NAMES, ObjectModel, get_object, resolve_name
from dkpmv.objects.symmetry import CanonicalPose, canonical_pose, enumerate_symmetries

__all__ = [
    "OBJECT_NAMES",
    "ObjectModel",
    "get_object",
    "resolve_name",
    "CanonicalPose",
    "canonical_pose",
    "enumerate_symmetries",
]
