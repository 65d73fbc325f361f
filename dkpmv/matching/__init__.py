"""Multi-view instance matching: per-view detections -> tracks of (view, instance).

>>> from dkpmv.matching import MatchingConfig, match_instances
>>> result = match_instances(keypoints, visible, K, T_cam_world, MatchingConfig())  # doctest: +SKIP
"""

from dkpmv.matching.config import MatchingConfig, MatchResult, Track
from dkpmv.matching.multiview import MultiViewMatcher, match_instances
from dkpmv.matching.relabel import keypoint_relabelings

__all__ = [
    "MatchingConfig",
    "MatchResult",
    "MultiViewMatcher",
    "Track",
    "keypoint_relabelings",
    "match_instances",
]
