"""What the multi-view matcher takes and returns: :class:`MatchingConfig` (the parameters,
configs/matching/default.yaml), :class:`Track` (one physical object's members) and
:class:`MatchResult` (tracks plus the per-view assignment)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["MatchingConfig", "Track", "MatchResult"]


@dataclass(frozen=True)
class MatchingConfig:
    """Parameters of :func:`match_instances` (configs/matching/default.yaml).

    Fields:
        sampson_threshold_px: largest Sampson distance (px, per ``statistic``) of a seed pair.
        reprojection_threshold_px: largest reprojection error (px, per ``statistic``) for
            an instance of another view to join a track.
        min_common_keypoints: keypoints that must be visible in both instances (pair) or
            triangulated and visible (other views) for a distance to be defined.
        statistic: how a distance reduces its keypoints' errors: ``"mean"`` (the paper's
            wording; breaks down with ~10% outlier keypoints), ``"median"`` (default), or
            ``"quantile"`` (the ``quantile``-th: survives ~30% outlier keypoints per view,
            since a keypoint is clean in a distance only if it is clean in every view
            involved, but lets more false detections through than the median).
        quantile: the quantile used by ``statistic="quantile"``, in (0, 1).
        assignment: ``"hungarian"`` (optimal one-to-one) or ``"greedy"`` (cheapest first) in
            the non-seed views.
        seed_all_pairs: also seed tracks from further view pairs, by baseline, for instances
            still unmatched; off = only the closest pair seeds tracks.
        candidate_triangulation: score a candidate instance of view w by the reprojection
            error in w of the track's points triangulated from its members AND the candidate
            (``costs.candidate_reprojection_costs``); off = the plain reprojection error of
            the track's current points (``costs.reprojection_costs``), re-triangulated from
            all members after every view. On is robust to the large depth uncertainty of a
            short-baseline seed pair; with many members both agree.
        max_keypoints: distances use an evenly spread fixed subset of at most this many
            keypoints (None = all); the tracks' ``points_3d`` always use all keypoints.
            128: two views that see different faces of a part may share only ~10 % of
            its keypoints, too few of 64 for ``min_common_keypoints`` (clean-oracle Gear,
            4 views: match recall 95.9 % at 64, 98.9 % at 128).
        min_baseline_mm: view pairs closer than this are skipped (degenerate epipolar
            geometry).
        adaptive_thresholds: scale both thresholds with the observed keypoint noise: the
            robust scale s of the first seed pair's distances (median of its mutual-nearest
            distances below ``max_threshold_scale`` x ``sampson_threshold_px``) gives the
            factor clip(``adaptive_factor`` s / ``sampson_threshold_px``,
            ``min_threshold_scale``, ``max_threshold_scale``). Accurate keypoints tighten
            the gates (a neighbouring part under some symmetry relabelling no longer fits
            within the fixed pixels); a weaker network widens them (losing precision
            gradually) instead of losing recall at a fixed pixel value. Off = the fixed
            values.
        adaptive_factor: gate in multiples of the noise scale.
        max_threshold_scale, min_threshold_scale: the most the gates may widen / tighten.
        candidate_elements: (symmetric objects, candidate scoring) how many of a
            candidate's symmetry relabellings get the re-triangulated cost: those whose
            keypoints best fit the track's current points by plain reprojection (the
            others, up to 26 for the Gear, are not scored).
        repair: after construction, eject members that disagree with the rest of their
            track and offer every unmatched detection to the tracks that lack its view, so
            wrong seeds and fragments are fixed (``repair.repair_tracks``).
        relabel_rounds: (symmetric objects, with ``repair``) rounds of re-choosing each
            member's relabelling against its track's other members (2D reprojection).
        orientation_gate_deg: with per-detection orientations (single-view PnP,
            :mod:`~dkpmv.matching.orientation`; the pipeline computes them for symmetric
            objects only), a detection may join a track, or seed one with another
            detection, under relabelling m only if its orientation composed with element m
            is within this angle (degrees) of the track's; None = no orientation cue (the
            keypoint distances alone choose among the group). 30° with
            ``orientation_nearest``: measured best of 12-60° on degraded-oracle and
            network keypoints (docs/benchmarks.md, "The orientation cue"); with
            ``orientation_adaptive_factor`` it is the narrowest gate.
        orientation_threshold_px: the single-view PnP RANSAC threshold, px.
        orientation_adaptive_factor: widen the gate with the orientation noise measured on
            the first seed pair (the median angle, to the nearest element, between the
            orientations of its mutual-nearest pairs by keypoint distance): gate =
            max(orientation_gate_deg, factor x median). A network whose single-view
            orientations are poor (the shipped Eye bolt's true pairs disagree by 41°
            median, the Gear's by 13°, the degraded oracle's by ~10°) would otherwise lose
            true matches to the veto. None = the fixed gate.
        orientation_max_gate_deg: a scene whose adaptive gate would exceed this drops the
            cue (its orientations are too noisy to tell elements apart).
        orientation_reoffer_veto: in the repair's last pass (every unmatched detection
            offered to the tracks lacking its view) the cue vetoes too; False (default): it
            only picks the element where one agrees, else the keypoint distances choose, so
            a detection the veto kept out of its track still joins it instead of staying
            out (with the shipped networks at 8 views: Gear estimates per valid GT 1.31 ->
            1.14, match R 89 -> 96 %; the degraded oracle's figures unchanged).
        orientation_nearest: the relabelling is the element nearest in orientation (within
            the gate); False = any element within the gate, the keypoint distances choose.
        orientation_veto: a candidate with no element within the gate may not join; False
            = it is scored under every relabelling, as without the cue.
    """

    sampson_threshold_px: float = 6.0
    reprojection_threshold_px: float = 10.0
    min_common_keypoints: int = 6
    statistic: str = "median"
    quantile: float = 0.25
    assignment: str = "hungarian"
    seed_all_pairs: bool = True
    candidate_triangulation: bool = True
    max_keypoints: int | None = 128
    min_baseline_mm: float = 1.0
    adaptive_thresholds: bool = True
    adaptive_factor: float = 3.0
    max_threshold_scale: float = 4.0
    min_threshold_scale: float = 1.0
    candidate_elements: int = 4
    repair: bool = True
    relabel_rounds: int = 2
    orientation_gate_deg: float | None = 30.0
    orientation_threshold_px: float = 8.0
    orientation_adaptive_factor: float | None = 2.5
    orientation_max_gate_deg: float = 90.0
    orientation_reoffer_veto: bool = False
    orientation_nearest: bool = True
    orientation_veto: bool = True

    def __post_init__(self) -> None:
        if self.orientation_gate_deg is not None and not 0 < self.orientation_gate_deg <= 180:
            raise ValueError("MatchingConfig.orientation_gate_deg: expected None or an angle "
                             f"in (0, 180] degrees, got {self.orientation_gate_deg}")
        if not self.orientation_threshold_px > 0:
            raise ValueError("MatchingConfig.orientation_threshold_px: expected > 0 px, got "
                             f"{self.orientation_threshold_px}")
        if self.candidate_elements < 1:
            raise ValueError("MatchingConfig.candidate_elements: expected >= 1, got "
                             f"{self.candidate_elements}")
        if (self.adaptive_factor <= 0 or self.max_threshold_scale < 1.0
                or not 0.0 < self.min_threshold_scale <= 1.0):
            raise ValueError("MatchingConfig: expected adaptive_factor > 0, "
                             "max_threshold_scale >= 1 and 0 < min_threshold_scale <= 1, got "
                             f"{self.adaptive_factor}, {self.max_threshold_scale}, "
                             f"{self.min_threshold_scale}")
        if self.sampson_threshold_px <= 0 or self.reprojection_threshold_px <= 0:
            raise ValueError("MatchingConfig: thresholds must be > 0 px")
        if self.min_common_keypoints < 1:
            raise ValueError("MatchingConfig.min_common_keypoints: expected >= 1")
        if self.statistic not in ("mean", "median", "quantile"):
            raise ValueError(
                "MatchingConfig.statistic: expected 'mean', 'median' or 'quantile', "
                f"got {self.statistic!r}"
            )
        if not 0.0 < self.quantile < 1.0:
            raise ValueError(f"MatchingConfig.quantile: expected in (0, 1), got {self.quantile}")
        if self.assignment not in ("hungarian", "greedy"):
            raise ValueError(
                "MatchingConfig.assignment: expected 'hungarian' or 'greedy', "
                f"got {self.assignment!r}"
            )

    @property
    def reduction(self) -> str | float:
        """``statistic`` as the distance functions take it ("mean", "median" or a quantile)."""
        return self.quantile if self.statistic == "quantile" else self.statistic


@dataclass
class Track:
    """One physical object: which instance it is in each view that sees it.

    Fields:
        members: view index -> instance index in that view (at least two views).
        seed_views: the view pair (u, v) that seeded the track.
        costs_px: view index -> cost with which the member joined (mean Sampson distance
            for the seed views, mean reprojection error for the others), px.
        points_3d: (N, 3) keypoints triangulated from all members, world frame, mm; NaN
            where fewer than two members see a keypoint.
        relabeling: view index -> row m of the matcher's ``relabelings`` that maps the
            member's keypoints onto the first seed view's labelling (keypoint n of the
            member is its keypoint ``relabelings[m, n]``); all 0 without symmetries.
    """

    members: dict[int, int]
    seed_views: tuple[int, int]
    costs_px: dict[int, float] = field(default_factory=dict)
    points_3d: np.ndarray | None = None
    relabeling: dict[int, int] = field(default_factory=dict)

    @property
    def views(self) -> list[int]:
        return sorted(self.members)

    def __len__(self) -> int:
        return len(self.members)


@dataclass
class MatchResult:
    """Tracks plus the per-view assignment.

    Fields:
        tracks: list of :class:`Track`.
        assignment: per view, (I_v,) int track index of every instance, -1 = unmatched.
        timings_ms: wall time of the matching, ms (``{"total": ...}``).
        thresholds_px: the (seed, join) gates used, px (the fixed ones, or widened by the
            noise scale with ``adaptive_thresholds``).
        noise_px: the robust noise scale of the first seed pair, px (None when not
            estimated).
        orientation_gate_deg: the orientation cue's gate, degrees (None without the cue).
        orientation_used: whether the cue was applied (False: off, or dropped as too noisy).
    """

    tracks: list[Track]
    assignment: list[np.ndarray]
    timings_ms: dict[str, float] = field(default_factory=dict)
    thresholds_px: tuple[float, float] | None = None
    noise_px: float | None = None
    orientation_gate_deg: float | None = None
    orientation_used: bool = False

    @property
    def unmatched(self) -> list[tuple[int, int]]:
        """(view, instance) pairs that belong to no track."""
        return [(v, int(i)) for v, a in enumerate(self.assignment) for i in np.flatnonzero(a < 0)]
