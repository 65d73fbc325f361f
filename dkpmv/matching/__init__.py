"""Multi-view instance matching: per-view detections -> tracks of (view, instance).

>>> from dkpmv.matching import MatchingConfig, match_instances
>>> result = match_instances(keypoints, visible, K, T_cam_world, MatchingConfig())  # doctest: +SKIP
"""

from dkpmv.matching.multiview import (
    MatchingConfig,
    MatchingScores,
    MatchResult,
    MultiViewMatcher,
    Track,
    match_instances,
    matching_precision_recall,
)

__all__ = [
    "MatchingConfig",
    "MatchingScores",
    "MatchResult",
    "MultiViewMatcher",
    "Track",
    "match_instances",
    "matching_precision_recall",
]
