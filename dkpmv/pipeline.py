"""Views -> detections -> keypoints -> tracks -> poses: the DKPMV multi-view pipeline.

:class:`MultiViewPoseEstimator` wires a detector (``dkpmv.detection``), a keypoint source
(``dkpmv.models.KeypointPredictor``), the multi-view matcher (``dkpmv.matching``) and one
or more pose solvers (``dkpmv.pose``) for one object type. The expensive part (detection,
network, matching, and with ``complete_views`` the boxes a track gains in the views its
detections miss, :mod:`dkpmv.matching.completion`) runs once per scene in
:meth:`~MultiViewPoseEstimator.observe`; every solver then runs on the same tracks and
keypoints in :meth:`~MultiViewPoseEstimator.solve`, so baselines are compared on identical
inputs.

Frames and units: world mm, ``T_cam_world`` (V, 4, 4) world -> camera, ``K`` (V, 3, 3),
image pixels with integer pixel centres.

Length (~670 lines): one class and its result types; about a third is the documentation
of :class:`PipelineConfig`'s scoring, deduplication, relabelling and completion rules,
which the estimator's methods implement (the completion's geometry is
:mod:`dkpmv.matching.completion`). Construction from configs is :mod:`dkpmv.build`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial.distance import pdist

from dkpmv.configs import mutable_schema
from dkpmv.data.boxes import box_iou
from dkpmv.detection.base import Detection, DetectionContext, Detector, detections_to_arrays
from dkpmv.geometry.camera import check_intrinsics
from dkpmv.geometry.epipolar import fundamental_from_cameras
from dkpmv.geometry.transforms import check_transforms, transform_points
from dkpmv.matching import MatchResult, MultiViewMatcher, keypoint_relabelings
from dkpmv.matching.completion import (
    Completion,
    propose_boxes,
    propose_completions,
    seed_pair_costs,
    verify_completions,
)
from dkpmv.matching.config import MatchingConfig, Track
from dkpmv.matching.orientation import (
    detection_orientations,
    detection_poses,
    orientation_agreement,
)
from dkpmv.matching.tracks import triangulate_full
from dkpmv.pose import MultiViewKeypoints, PoseEstimate, Solver
from dkpmv.pose.symmetry import resolve_view_symmetries, symmetric_model_points

__all__ = [
    "PipelineSchema",
    "KeypointSource",
    "SceneKeypointSource",
    "PipelineConfig",
    "ViewKeypoints",
    "SceneObservations",
    "ObjectPose",
    "SceneEstimate",
    "MultiViewPoseEstimator",
]


class KeypointSource(Protocol):
    """Anything that predicts the N model keypoints in boxes of an image.

    ``predict(image, boxes (M, 4) xyxy)`` returns an object with ``keypoints`` (M, N, 2)
    image px, ``visible`` (M, N) bool and ``confidence`` (M, N) in [0, 1]
    (:class:`dkpmv.models.KeypointPrediction`).
    """

    def predict(self, image: np.ndarray, boxes: np.ndarray): ...


class SceneKeypointSource(Protocol):
    """A keypoint source that also sees the scene, e.g. the ground-truth oracle
    (:mod:`dkpmv.oracle`): the pipeline calls ``predict_view`` instead of ``predict`` when a
    source has it.

    ``predict_view(image, detections, view, context)`` gets view ``view``'s image, its
    detections (with ``gt_instance_id`` where the detector knows it) and the scene's
    :class:`DetectionContext`, and returns what ``predict`` returns for those boxes.
    """

    def predict_view(self, image: np.ndarray, detections: Sequence[Detection], view: int,
                     context: DetectionContext): ...


DEDUP_MODES = ("merge", "suppress", "none")


@dataclass(frozen=True)
class PipelineConfig:
    """Options of :class:`MultiViewPoseEstimator`.

    Fields:
        min_track_views: tracks seen in fewer views are not solved (a pose needs >= 2).
        use_confidence_weights: weigh each keypoint in the solver (the paper's future
            work) by the source's calibrated weight (``weights`` of the prediction: inverse
            variances from the checkpoint's confidence calibration,
            :mod:`dkpmv.models.calibration`), or by its raw confidence when the source
            gives none; off = every visible keypoint weighs 1.
        calibrated_weights: False ignores the source's calibrated weights and weighs by
            the raw confidence (the behaviour before calibration, for ablations).
        min_confidence: keypoints with lower confidence are treated as not visible.
        score: how an estimate is scored for ranking: ``inlier_fraction`` (inlier (point,
            view) observations / visible ones, times the fraction of the keypoints seen in
            >= 2 views that have >= 2 inlier views) or ``inlier_count`` (inlier
            observations / N). Either counts an observation as an inlier when its
            reprojection error at the estimate is below ``score_gate_px``, the same gate
            for every estimate and solver, so scores rank estimates of different tracks
            fairly (the solver's own noise-adaptive gates widen with a track's noise, and
            a coarse estimate would then score as well as a good one).
        score_gate_px: the scoring gate, px (None: the solver's own ``inliers``).
        min_score: estimates scoring below this are dropped (reported in ``failures``),
            e.g. a pose floating above the bin from two mismatched views (score 0.06). On
            the shipped networks' test scenes (Gear, Zigzag, Tube fitting, 4 and 8 views)
            0.1 removes 16 of 137 wrong estimates and none of 556 correct ones (lowest
            correct: 0.24); 0.2 would remove 21, but cost 2 of 113 correct Tube fitting
            estimates with degraded oracle keypoints. 0 keeps every estimate.
        dedup: one estimate per physical object. Two estimates are one object when their
            poses agree up to symmetry: the mean distance between the model keypoints at
            one pose and at the other (minimum over the symmetry group) is below
            ``dedup_fraction`` x the keypoint set's diameter, the ADD criterion; two real
            parts that close would interpenetrate. ``merge`` (default): the better-scored
            estimate is re-solved on the union of both tracks' views (its own detection
            where both use one view) and the re-solved pose kept when it scores at least
            as well; ``suppress``: the lower-scored one is dropped; ``none``: keep all.
        dedup_fraction: the agreement threshold, a fraction of the diameter.
        relabel_tracks: for SAT keypoints of a symmetric object (a symmetry group given),
            relabel every member view of a track into the track's one labelling with the
            matcher's per-member relabelling (exact for orbit keypoints), and solve without
            the group: the views' elements are then fixed jointly by the matching over all
            views instead of per view at the solver's intermediate pose, which locks in
            inconsistent elements near a half-tooth rotation of the Gear. False: per-view
            labels and the group go to the solver, which resolves each view's element.
        relabel_min_score: a relabelled track whose estimate scores below this is also
            solved with per-view labels and the group; the better-scored estimate is kept.
        relabel_at_pose: rounds of re-choosing each member view's relabelling at the
            track's estimate (the element whose relabelled keypoints best fit the
            estimate's projection, median error) and re-solving when one changed, kept when
            it scores at least as well. The matcher chooses elements before any pose is
            known; a track with one view under a wrong element gives an estimate between
            two elements (degraded-oracle Chrome screw, 8 views: 6 of 115 objects 22-29°
            off about the axis, 1 mm in translation), at which every view's right element
            is plain. 0 = off.
        complete_views: after matching, look for each track's object in the views where
            it has no member (:mod:`dkpmv.matching.completion`): a box at its projection
            where no detection covers it, keypoints predicted there, and the box joins the
            track when the track's 3D points explain those keypoints (the matcher's join
            gate). It recovers the views a learned detector misses; such boxes are
            ``Detection.origin == "completion"`` and detection metrics leave them out.
            Sources that read the scene (the oracle) are not completed. On the shipped
            networks' test scenes with the built-in detector it adds 0 to +3 points of
            ADD or (5mm,10°) per object and view count (Gear 8 views (5mm,10°) 63.4 ->
            66.3), costs one point on DIN's weakest keypoints, and with ground-truth boxes
            it is level (docs/benchmarks.md, "Completing tracks").
        completion_max_iou: no box is proposed where a detection of that view overlaps the
            projection by this IoU or more (the matcher already weighed it).
        completion_gate_scale: a completed box joins when its cost is at most this times
            the matcher's join gate (and a single-view seed's pair, below, at most this
            times its seed gate).
        seed_single_views: with ``complete_views``, also seed tracks from the detections
            no track holds (an object the detector found in one view only): the
            detection's single-view pose (PnP) places a box in the other views, the box
            whose keypoints pass the matcher's seed rule with the detection's (Sampson
            distance, best relabelling, and single-view orientations that agree) makes a
            two-view track with it, and that track is completed in the remaining views
            like the matcher's. Off by default: on the shipped networks with the built-in
            detector it recovers a few objects (Gear 4 views (5mm,10°) 55.1 -> 59.2, 8
            views ADD 94.1 -> 95.0) but most seeded estimates lie on no part (8-19 % more
            estimates per object; docs/benchmarks.md, "Seeding tracks from one view").
        seed_min_score: the detector score a detection needs to seed a track alone (one
            view is weaker evidence than two; most unmatched low-score boxes are false
            positives).
    """

    min_track_views: int = 2
    use_confidence_weights: bool = True
    calibrated_weights: bool = True
    min_confidence: float = 0.0
    score: str = "inlier_fraction"
    score_gate_px: float | None = 8.0
    min_score: float = 0.1
    dedup: str = "merge"
    dedup_fraction: float = 0.1
    relabel_tracks: bool = True
    relabel_min_score: float = 0.9
    relabel_at_pose: int = 1
    complete_views: bool = True
    completion_max_iou: float = 0.5
    completion_gate_scale: float = 1.0
    seed_single_views: bool = False
    seed_min_score: float = 0.4

    def __post_init__(self) -> None:
        if self.min_track_views < 2:
            raise ValueError(f"min_track_views: expected >= 2, got {self.min_track_views}")
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ValueError(
                f"min_confidence: expected a value in [0, 1], got {self.min_confidence}"
            )
        if self.relabel_at_pose < 0:
            raise ValueError(f"relabel_at_pose: expected >= 0 rounds, got {self.relabel_at_pose}")
        if self.score not in ("inlier_fraction", "inlier_count"):
            raise ValueError(
                f"score: expected 'inlier_fraction' or 'inlier_count', got {self.score!r}"
            )
        if not 0.0 <= self.min_score <= 1.0:
            raise ValueError(f"min_score: expected a value in [0, 1], got {self.min_score}")
        if self.score_gate_px is not None and not self.score_gate_px > 0:
            raise ValueError(f"score_gate_px: expected > 0 or None, got {self.score_gate_px}")
        if self.dedup not in DEDUP_MODES:
            raise ValueError(f"dedup: expected one of {DEDUP_MODES}, got {self.dedup!r}")
        if not 0.0 < self.dedup_fraction < 1.0:
            raise ValueError(f"dedup_fraction: expected in (0, 1), got {self.dedup_fraction}")
        if not self.completion_gate_scale > 0:
            raise ValueError(f"completion_gate_scale: expected > 0, got "
                             f"{self.completion_gate_scale}")
        if not 0.0 <= self.seed_min_score <= 1.0:
            raise ValueError(f"seed_min_score: expected in [0, 1], got {self.seed_min_score}")
        if not 0.0 < self.completion_max_iou <= 1.0:
            raise ValueError(f"completion_max_iou: expected in (0, 1], got "
                             f"{self.completion_max_iou}")


PipelineSchema = mutable_schema(PipelineConfig, "PipelineSchema")


@dataclass
class ViewKeypoints:
    """Keypoints of the I detections of one view.

    Fields: keypoints (I, N, 2) image px; visible (I, N) bool; confidence (I, N);
    weights (I, N) the source's solver weights (calibrated, in (0, 1]) or None.
    """

    keypoints: np.ndarray
    visible: np.ndarray
    confidence: np.ndarray
    weights: np.ndarray | None = None

    def appended(self, other: ViewKeypoints, rows: np.ndarray) -> ViewKeypoints:
        """These detections followed by rows ``rows`` of ``other`` (the same source, e.g.
        boxes added to the view later); weights are kept where both have them (a view
        without detections has none to lose)."""
        mine = self.weights
        if mine is None and not len(self.keypoints) and other.weights is not None:
            mine = other.weights[:0]
        weights = (None if mine is None or other.weights is None
                   else np.concatenate([mine, other.weights[rows]]))
        return ViewKeypoints(np.concatenate([self.keypoints, other.keypoints[rows]]),
                             np.concatenate([self.visible, other.visible[rows]]),
                             np.concatenate([self.confidence, other.confidence[rows]]),
                             weights)


@dataclass
class SceneObservations:
    """Everything a solver needs from one scene, computed once.

    Fields:
        K: (V, 3, 3); T_cam_world: (V, 4, 4).
        detections: per view, its detections.
        keypoints: per view, :class:`ViewKeypoints` of those detections.
        matches: the multi-view tracks.
        timings_ms: {"detection", "keypoints", "matching"} for the scene, ms.
    """

    K: np.ndarray
    T_cam_world: np.ndarray
    detections: list[list[Detection]]
    keypoints: list[ViewKeypoints]
    matches: MatchResult
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def num_views(self) -> int:
        return len(self.detections)


@dataclass
class ObjectPose:
    """One estimated object.

    Fields:
        T_world_obj: (4, 4) object -> world, mm.
        score: ranking score in [0, 1] (see :class:`PipelineConfig`).
        support: view index -> detection index of the track's members.
        estimate: the solver's full result (inliers, timings, reconstruction).
    """

    T_world_obj: np.ndarray
    score: float
    support: dict[int, int]
    estimate: PoseEstimate


@dataclass
class SceneEstimate:
    """All objects found in a scene by one solver, with per-stage timings (ms).

    Fields: objects; timings_ms; failures (solver messages of tracks without a pose);
    n_duplicates (estimates merged into or suppressed by another of the same object).
    """

    objects: list[ObjectPose]
    timings_ms: dict[str, float]
    failures: list[str] = field(default_factory=list)
    n_duplicates: int = 0

    @property
    def poses(self) -> np.ndarray:
        """(E, 4, 4) estimated T_world_obj."""
        if not self.objects:
            return np.zeros((0, 4, 4))
        return np.stack([o.T_world_obj for o in self.objects])

    @property
    def scores(self) -> np.ndarray:
        """(E,) scores."""
        return np.array([o.score for o in self.objects], dtype=np.float64)


class MultiViewPoseEstimator:
    """Detector + keypoint network + matcher + solver for one object type.

    Args:
        detector: per-view boxes (``dkpmv.detection``).
        keypoints: the keypoint source (``KeypointPredictor``).
        matcher: multi-view instance matcher.
        model_points: (N, 3) the object's N model keypoints, mm, object frame, in the order
            the keypoint source predicts them.
        solver: default solver of :meth:`estimate`.
        class_id: the object class the detector is asked for (BOP obj_id - 1).
        config: :class:`PipelineConfig`.
        symmetries: optional (M, 4, 4) object-frame symmetry group (identity included, e.g.
            ``ObjectModel.symmetry_transforms()``) passed to the solver, for a keypoint
            source trained with SAT labels (each view labelled with its own element).
    """

    def __init__(
        self,
        detector: Detector,
        keypoints: KeypointSource,
        matcher: MultiViewMatcher,
        model_points: np.ndarray,
        solver: Solver,
        class_id: int = 0,
        config: PipelineConfig | None = None,
        symmetries: np.ndarray | None = None,
    ) -> None:
        P = np.asarray(model_points, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
            raise ValueError(f"model_points: expected finite (N, 3) mm, got shape {P.shape}")
        self.detector = detector
        self.keypoint_source = keypoints
        self.matcher = matcher
        self.model_points = P
        self.solver = solver
        self.class_id = int(class_id)
        self.config = config or PipelineConfig()
        self.symmetries = None
        if symmetries is not None:
            G = np.asarray(symmetries, dtype=np.float64)
            if G.ndim != 3 or G.shape[1:] != (4, 4) or len(G) < 1 or not np.all(np.isfinite(G)):
                raise ValueError(f"symmetries: expected finite (M, 4, 4), got shape {G.shape}")
            self.symmetries = G
        # SAT keypoints label each view with its own element: the matcher relabels them.
        self.relabelings = keypoint_relabelings(P, self.symmetries)
        sub = np.unique(np.linspace(0, len(P) - 1, min(len(P), 64)).astype(int))
        self._dedup_points = P[sub]  # enough keypoints to tell two poses apart
        G = self.symmetries if self.symmetries is not None else np.eye(4)[None]
        self._dedup_sym_points = symmetric_model_points(self._dedup_points, G)
        self._sym_points = symmetric_model_points(P, G)  # (M, N, 3)
        # relabelling row of each element's inverse: a view whose labels are the
        # projections of T S_e p needs row e⁻¹ to be relabelled onto T's labelling
        self._inverse_element = np.argmin(np.linalg.norm(
            G[:, None] @ G[None] - np.eye(4), axis=(-2, -1)), axis=0)
        self.diameter = float(np.max(pdist(P))) if len(P) > 1 else 0.0

    # -- the expensive, solver-independent part ------------------------------------------
    def observe(
        self,
        images: Sequence[np.ndarray],
        K: np.ndarray,
        T_cam_world: np.ndarray,
        context: DetectionContext | None = None,
    ) -> SceneObservations:
        """Detect, predict keypoints and match instances across the V views.

        Args:
            images: V images, (H, W) grayscale or (H, W, 3) RGB uint8.
            K: (V, 3, 3) intrinsics; T_cam_world: (V, 4, 4) world -> camera.
            context: what the detector may use besides the images (simulated detectors
                read ground truth from it); its cameras are filled in when missing.
        """
        K = check_intrinsics(K)
        T_cam_world = check_transforms(T_cam_world, "T_cam_world")
        V = len(images)
        if K.shape != (V, 3, 3) or T_cam_world.shape != (V, 4, 4):
            raise ValueError(
                f"K, T_cam_world: expected ({V}, 3, 3) and ({V}, 4, 4) for {V} images, "
                f"got {K.shape} and {T_cam_world.shape}"
            )
        if context is None:
            context = DetectionContext(class_id=self.class_id)
        if context.K is None:
            context.K = K
        if context.T_cam_world is None:
            context.T_cam_world = T_cam_world

        t0 = time.perf_counter()
        detections = self.detector.detect(list(images), context)
        t1 = time.perf_counter()
        N = self.model_points.shape[0]
        per_view: list[ViewKeypoints] = []
        scene_aware = hasattr(self.keypoint_source, "predict_view")
        for v, (image, dets) in enumerate(zip(images, detections)):
            boxes, _, _ = detections_to_arrays(dets)
            if len(boxes) == 0:
                per_view.append(ViewKeypoints(np.zeros((0, N, 2)), np.zeros((0, N), bool),
                                              np.zeros((0, N))))
                continue
            if scene_aware:
                pred = self.keypoint_source.predict_view(image, dets, v, context)
            else:
                pred = self.keypoint_source.predict(image, boxes)
            per_view.append(self._view_keypoints(pred, len(boxes)))
        t2 = time.perf_counter()
        extra = {} if self.relabelings is None else {"relabelings": self.relabelings}
        extra.update(self._orientations(per_view, K, T_cam_world))
        matches = self.matcher.match(
            [vk.keypoints for vk in per_view], [vk.visible for vk in per_view], K, T_cam_world,
            **extra,
        )
        t3 = time.perf_counter()
        if self.config.complete_views and not scene_aware:
            self._complete_views(images, K, T_cam_world, detections, per_view, matches)
        t4 = time.perf_counter()
        return SceneObservations(
            K=K,
            T_cam_world=T_cam_world,
            detections=detections,
            keypoints=per_view,
            matches=matches,
            timings_ms={
                "detection": 1e3 * (t1 - t0),
                "keypoints": 1e3 * (t2 - t1),
                "matching": 1e3 * (t3 - t2),
                "completion": 1e3 * (t4 - t3),
            },
        )

    def _view_keypoints(self, pred, n_boxes: int) -> ViewKeypoints:
        """A keypoint source's prediction for ``n_boxes`` boxes as :class:`ViewKeypoints`
        (shape checked, ``min_confidence`` applied)."""
        N = self.model_points.shape[0]
        kp = np.asarray(pred.keypoints, dtype=np.float64)
        if kp.shape != (n_boxes, N, 2):
            raise ValueError(
                f"keypoint source returned keypoints of shape {kp.shape}, expected "
                f"({n_boxes}, {N}, 2): its keypoints must be the model_points'"
            )
        conf = np.asarray(pred.confidence, dtype=np.float64)
        visible = np.asarray(pred.visible, dtype=bool) & (conf >= self.config.min_confidence)
        weights = getattr(pred, "weights", None)
        weights = None if weights is None else np.asarray(weights, dtype=np.float64)
        return ViewKeypoints(kp, visible, conf, weights)

    def _covered(self, box: np.ndarray, boxes: np.ndarray) -> bool:
        """Whether one of a view's detection ``boxes`` (M, 4) overlaps ``box`` (4,) by
        ``completion_max_iou`` or more (the matcher already weighed it)."""
        return bool(len(boxes)) and float(box_iou(box[None], boxes).max()) >= (
            self.config.completion_max_iou)

    def _complete_views(self, images: Sequence[np.ndarray], K: np.ndarray,
                        T_cam_world: np.ndarray, detections: list[list[Detection]],
                        per_view: list[ViewKeypoints], matches: MatchResult) -> None:
        """``complete_views`` and ``seed_single_views`` (:class:`PipelineConfig`): add
        verified boxes to the tracks and new tracks seeded by single views, in place
        (appended to ``detections``, ``per_view``, ``matches.tracks`` and
        ``matches.assignment``)."""
        mcfg = getattr(self.matcher, "config", None) or MatchingConfig()
        seed_gate, join_gate = (matches.thresholds_px if matches.thresholds_px is not None
                                else (mcfg.sampson_threshold_px, mcfg.reprojection_threshold_px))
        scale = self.config.completion_gate_scale
        sizes = np.array([[im.shape[1], im.shape[0]] for im in images], dtype=np.float64)
        self._complete_tracks(range(len(matches.tracks)), scale * join_gate, mcfg, images, K,
                              T_cam_world, sizes, detections, per_view, matches)
        if self.config.seed_single_views:
            new = self._seed_single_views(scale * seed_gate, mcfg, images, K, T_cam_world,
                                          sizes, detections, per_view, matches)
            self._complete_tracks(new, scale * join_gate, mcfg, images, K, T_cam_world, sizes,
                                  detections, per_view, matches)

    def _uncovered(self, proposals: list[Completion], detections: list[list[Detection]]
                   ) -> list[Completion]:
        """The proposals no detection of their view covers (``completion_max_iou``)."""
        view_boxes = [detections_to_arrays(d)[0] for d in detections]
        return [p for p in proposals if not self._covered(p.box_xyxy, view_boxes[p.view])]

    def _add_members(self, v: int, boxes: np.ndarray, vk: ViewKeypoints, rows: np.ndarray,
                     track_ids: Sequence[int], relabeling_rows: Sequence[int],
                     costs_px: Sequence[float], detections: list[list[Detection]],
                     per_view: list[ViewKeypoints], matches: MatchResult) -> None:
        """Append boxes ``boxes[rows]`` of view v (keypoints ``vk``) as completion boxes,
        each joining its track of ``track_ids`` under its relabelling and cost."""
        first = len(detections[v])
        detections[v] = list(detections[v]) + [
            Detection(boxes[k], self.class_id, 0.0, origin="completion") for k in rows]
        per_view[v] = per_view[v].appended(vk, rows)
        for j, (t, m, c) in enumerate(zip(track_ids, relabeling_rows, costs_px)):
            track = matches.tracks[t]
            track.members[v] = first + j
            track.costs_px[v] = float(c)
            track.relabeling[v] = int(m)  # 0 without symmetries, as the matcher's
        matches.assignment[v] = np.concatenate(
            [np.asarray(matches.assignment[v], dtype=np.int64),
             np.asarray(track_ids, dtype=np.int64)])

    def _complete_tracks(self, track_ids, gate: float, mcfg: MatchingConfig,
                         images: Sequence[np.ndarray], K: np.ndarray, T_cam_world: np.ndarray,
                         sizes: np.ndarray, detections: list[list[Detection]],
                         per_view: list[ViewKeypoints], matches: MatchResult) -> None:
        """Boxes for tracks ``track_ids`` in the views where they have no member, joined
        when the track's points explain their keypoints (cost <= ``gate`` px)."""
        ids = list(track_ids)
        if not ids:
            return
        proposals = self._uncovered(
            [Completion(ids[p.track], p.view, p.box_xyxy) for p in propose_completions(
                [matches.tracks[t] for t in ids], self.model_points, K, T_cam_world, sizes)],
            detections)
        for v in sorted({p.view for p in proposals}):
            mine = [p for p in proposals if p.view == v]
            boxes = np.stack([p.box_xyxy for p in mine])
            vk = self._view_keypoints(self.keypoint_source.predict(images[v], boxes), len(mine))
            points = np.stack([matches.tracks[p.track].points_3d for p in mine])
            cost, row = verify_completions(points, vk.keypoints, vk.visible, K[v],
                                           T_cam_world[v], self.relabelings, mcfg.reduction,
                                           mcfg.min_common_keypoints)
            keep = np.flatnonzero(cost <= gate)
            if len(keep):
                self._add_members(v, boxes, vk, keep, [mine[k].track for k in keep],
                                  row[keep], cost[keep], detections, per_view, matches)

    def _seed_single_views(self, gate: float, mcfg: MatchingConfig,
                           images: Sequence[np.ndarray], K: np.ndarray,
                           T_cam_world: np.ndarray, sizes: np.ndarray,
                           detections: list[list[Detection]], per_view: list[ViewKeypoints],
                           matches: MatchResult) -> list[int]:
        """New two-view tracks from the detections no track holds (score at least
        ``seed_min_score``): each one's single-view pose places a box in the other views,
        and the box whose keypoints pass the matcher's seed rule with the detection's
        (Sampson distance <= ``gate`` px under a relabelling whose orientation agrees)
        pairs with it. Returns the new tracks' indices."""
        seeds = [(v, i) for v, i in matches.unmatched if detections[v][i].origin == "detector"
                 and detections[v][i].score >= self.config.seed_min_score]
        if not seeds:
            return []
        poses = np.full((len(seeds), 4, 4), np.nan)  # T_world_obj of each seed
        for v in sorted({v for v, _ in seeds}):
            rows = [k for k, (w, _) in enumerate(seeds) if w == v]
            inst = [seeds[k][1] for k in rows]
            poses[rows] = detection_poses(per_view[v].keypoints[inst], per_view[v].visible[inst],
                                          K[v], T_cam_world[v], self.model_points,
                                          mcfg.orientation_threshold_px)
        proposals = self._uncovered(propose_boxes(
            poses, [{v} for v, _ in seeds], self.model_points, K, T_cam_world, sizes),
            detections)
        found = []  # (cost, seed, view, boxes, keypoints, row in them, relabelling)
        for v in sorted({p.view for p in proposals}):
            mine = [p for p in proposals if p.view == v]
            boxes = np.stack([p.box_xyxy for p in mine])
            vk = self._view_keypoints(self.keypoint_source.predict(images[v], boxes), len(mine))
            cost, row = self._seed_costs([seeds[p.track] for p in mine],
                                         poses[[p.track for p in mine]], v, vk, mcfg, K,
                                         T_cam_world, per_view, matches)
            found.extend((float(cost[k]), mine[k].track, v, boxes, vk, k, int(row[k]))
                         for k in np.flatnonzero(cost <= gate))
        new: list[int] = []
        paired: set[int] = set()
        taken: dict[int, list[np.ndarray]] = {}  # per view, the boxes this pass added
        for cost, s, v, boxes, vk, k, m in sorted(found, key=lambda f: (f[0], f[1], f[2])):
            # best pair first; a box another seed already took in this pass is that seed's
            if s in paired or self._covered(boxes[k], np.reshape(taken.get(v, []), (-1, 4))):
                continue
            taken.setdefault(v, []).append(boxes[k])
            w, i = seeds[s]
            t = len(matches.tracks)
            matches.tracks.append(Track({w: i}, (w, v), {w: cost}, relabeling={w: 0}))
            matches.assignment[w][i] = t
            self._add_members(v, boxes, vk, np.array([k]), [t], [m], [cost], detections,
                              per_view, matches)
            paired.add(s)
            new.append(t)
        if new:
            perm = self.relabelings if self.relabelings is not None else (
                np.arange(len(self.model_points))[None])
            tracks = [matches.tracks[t] for t in new]
            points = triangulate_full(tracks, [vk.keypoints for vk in per_view],
                                      [vk.visible for vk in per_view], perm, K, T_cam_world)
            for track, X in zip(tracks, points):
                track.points_3d = X
        return new

    def _seed_costs(self, seeds: list[tuple[int, int]], seed_poses: np.ndarray, v: int,
                    vk: ViewKeypoints, mcfg: MatchingConfig, K: np.ndarray,
                    T_cam_world: np.ndarray, per_view: list[ViewKeypoints],
                    matches: MatchResult) -> tuple[np.ndarray, np.ndarray]:
        """Seed cost (F,) px and relabelling (F,) of F boxes of view v (keypoints ``vk``),
        each against its seed (view, instance) with single-view pose ``seed_poses``
        (F, 4, 4)."""
        kp_s = np.stack([per_view[w].keypoints[i] for w, i in seeds])
        vis_s = np.stack([per_view[w].visible[i] for w, i in seeds])
        views = [w for w, _ in seeds]
        F = fundamental_from_cameras(K[views], T_cam_world[views], K[v][None],
                                     T_cam_world[v][None])
        allowed = None
        if mcfg.orientation_gate_deg is not None:
            # One view is weak evidence, so the orientations must agree for every part, not
            # only symmetric ones as in the matcher: with a large group some relabelling of
            # almost any keypoints lies near the seed's epipolar lines, and a box on a
            # neighbour along them passes the Sampson test.
            R_cand = detection_orientations(vk.keypoints, vk.visible, K[v], T_cam_world[v],
                                            self.model_points, mcfg.orientation_threshold_px)
            G = self.symmetries if self.symmetries is not None else np.eye(4)[None]
            gate_deg = (matches.orientation_gate_deg if matches.orientation_used
                        else mcfg.orientation_gate_deg)
            allowed = orientation_agreement(seed_poses[:, :3, :3], R_cand, G[:, :3, :3],
                                            gate_deg, mcfg.orientation_nearest, veto=True,
                                            paired=True)
            allowed &= np.all(np.isfinite(R_cand), axis=(1, 2))[:, None]
        return seed_pair_costs(kp_s, vis_s, vk.keypoints, vk.visible, F, self.relabelings,
                               mcfg.reduction, mcfg.min_common_keypoints, allowed)

    # -- the solver part ---------------------------------------------------------------
    def _orientations(self, per_view: Sequence[ViewKeypoints], K: np.ndarray,
                      T_cam_world: np.ndarray) -> dict:
        """The matcher's orientation cue (``MatchingConfig.orientation_gate_deg``) for a
        symmetric object's SAT keypoints: each detection's single-view PnP orientation and
        the group's rotations; {} when off or without a group (there the cue would only
        veto: on the weaker networks' keypoints of parts without symmetry it cost more
        recall than it gave precision, docs/benchmarks.md)."""
        mcfg = getattr(self.matcher, "config", None)
        if self.relabelings is None or getattr(mcfg, "orientation_gate_deg", None) is None:
            return {}
        R = [detection_orientations(vk.keypoints, vk.visible, K[v], T_cam_world[v],
                                    self.model_points, mcfg.orientation_threshold_px)
             for v, vk in enumerate(per_view)]
        return {"orientations": R, "element_rotations": self.symmetries[:, :3, :3]}

    def track_keypoints(self, obs: SceneObservations, members: Mapping[int, int],
                        relabeling: Mapping[int, int] | None = None) -> MultiViewKeypoints:
        """The solver input of one track: (V, N) arrays, views outside the track invisible.

        ``relabeling`` (view -> row of ``self.relabelings``, :attr:`Track.relabeling`)
        re-indexes each member's keypoints into the track's one labelling: keypoint n of
        view v becomes its keypoint ``relabelings[relabeling[v], n]`` (invisible where that
        has no exact partner).
        """
        V = obs.num_views
        N = self.model_points.shape[0]
        kp = np.zeros((V, N, 2))
        vis = np.zeros((V, N), dtype=bool)
        w = np.zeros((V, N))
        for v, i in members.items():
            vk = obs.keypoints[v]
            idx = np.arange(N)
            if relabeling is not None and self.relabelings is not None:
                idx = self.relabelings[relabeling.get(v, 0)]
            ok = idx >= 0
            idx = np.maximum(idx, 0)
            kp[v] = vk.keypoints[i][idx]
            vis[v] = vk.visible[i][idx] & ok
            calibrated = vk.weights is not None and self.config.calibrated_weights
            w[v] = (vk.weights if calibrated else vk.confidence)[i][idx]
        weights = np.clip(w, 0.0, 1.0) if self.config.use_confidence_weights else None
        return MultiViewKeypoints(keypoints=kp, visible=vis, K=obs.K,
                                  T_cam_world=obs.T_cam_world, weights=weights)

    def track_input(self, obs: SceneObservations, track) -> tuple[MultiViewKeypoints,
                                                                    np.ndarray | None]:
        """The solver's observations and symmetry group for one track: with
        ``relabel_tracks`` and a symmetry group, the keypoints relabelled into the track's
        one labelling and no group (the matcher resolved the views' elements jointly);
        otherwise the per-view labels and the group (the solver resolves each view)."""
        if self.config.relabel_tracks and self.relabelings is not None and track.relabeling:
            return self.track_keypoints(obs, track.members, track.relabeling), None
        return self.track_keypoints(obs, track.members), self.symmetries

    def _score(self, est: PoseEstimate, track_obs: MultiViewKeypoints) -> float:
        n_visible = int(track_obs.visible.sum())
        if not est.success or n_visible == 0:
            return 0.0
        inliers = est.inliers
        if self.config.score_gate_px is not None and est.errors_px is not None:
            inliers = est.errors_px < self.config.score_gate_px
        n_inlier = int(inliers.sum())
        if self.config.score == "inlier_count":
            return n_inlier / float(self.model_points.shape[0] * obs_views(track_obs))
        # Coverage among the keypoints the track sees in two or more views (relabelled
        # tracks hide the few keypoints without an exact symmetric partner).
        seen = track_obs.visible.sum(axis=0) >= 2
        covered = float(np.mean(inliers.sum(axis=0)[seen] >= 2)) if seen.any() else 0.0
        return (n_inlier / n_visible) * covered

    def solve(self, obs: SceneObservations, solver: Solver | None = None) -> SceneEstimate:
        """Run ``solver`` (default: the pipeline's) on every track of ``obs``."""
        solver = solver or self.solver
        objects: list[ObjectPose] = []
        failures: list[str] = []
        t0 = time.perf_counter()
        for track in obs.matches.tracks:
            if len(track.members) < self.config.min_track_views:
                continue
            track_obs, group = self.track_input(obs, track)
            est = solver.estimate(track_obs, self.model_points, symmetries=group)
            score = self._score(est, track_obs) if est.success else 0.0
            relabelled = group is None and self.symmetries is not None
            if relabelled:
                est, score = self._relabel_at_pose(obs, track.members, est, score,
                                                   track.relabeling, solver)
            if relabelled and score < self.config.relabel_min_score:
                # A member relabelled with a wrong element: let the solver resolve every
                # view's element itself, and keep the better-scored estimate.
                raw_obs = self.track_keypoints(obs, track.members)
                alt = solver.estimate(raw_obs, self.model_points, symmetries=self.symmetries)
                alt_score = self._score(alt, raw_obs) if alt.success else 0.0
                if alt_score > score:
                    est, score = alt, alt_score
            if not est.success:
                failures.append(est.message)
                continue
            if score < self.config.min_score:
                failures.append(f"score {score:.2f} below min_score {self.config.min_score}")
                continue
            objects.append(ObjectPose(T_world_obj=est.T_world_obj, score=score,
                                      support=dict(track.members), estimate=est))
        n_before = len(objects)
        if self.config.dedup != "none":
            objects = self.deduplicate(objects, obs, solver)
        timings = dict(obs.timings_ms)
        timings["solver"] = 1e3 * (time.perf_counter() - t0)
        return SceneEstimate(objects=objects, timings_ms=timings, failures=failures,
                             n_duplicates=n_before - len(objects))

    def relabeling_at_pose(self, obs: SceneObservations, members: Mapping[int, int],
                           T_world_obj: np.ndarray, current: Mapping[int, int]
                           ) -> dict[int, int]:
        """Each member view's relabelling (row of ``self.relabelings``) at the pose
        ``T_world_obj`` (4, 4): the view's element there
        (:func:`~dkpmv.pose.symmetry.resolve_view_symmetries` on its own labels, MSAC at
        ``score_gate_px``), inverted; a view no element explains keeps ``current``."""
        raw = self.track_keypoints(obs, members)
        index, _ = resolve_view_symmetries(raw, self._sym_points, T_world_obj,
                                           self.config.score_gate_px or 8.0)
        return {v: int(self._inverse_element[index[v]]) if index[v] >= 0
                else int(current.get(v, 0)) for v in sorted(members)}

    def _relabel_at_pose(self, obs: SceneObservations, members: Mapping[int, int],
                         est: PoseEstimate, score: float, used: Mapping[int, int],
                         solver: Solver) -> tuple[PoseEstimate, float]:
        """``relabel_at_pose`` rounds: re-choose the views' elements at the estimate and
        re-solve while one changes (``used``: the relabelling ``est`` was solved with); the
        re-solved estimate is kept when it scores at least as well (:class:`PipelineConfig`)."""
        if not est.success:
            return est, score
        for _ in range(self.config.relabel_at_pose):
            relabeling = self.relabeling_at_pose(obs, members, est.T_world_obj, used)
            if relabeling == {v: used.get(v, 0) for v in relabeling}:
                break
            track_obs = self.track_keypoints(obs, members, relabeling)
            alt = solver.estimate(track_obs, self.model_points, symmetries=None)
            alt_score = self._score(alt, track_obs) if alt.success else 0.0
            if alt_score < score:
                break
            est, score, used = alt, alt_score, relabeling
        return est, score

    # -- one estimate per object -------------------------------------------------------
    def same_object(self, poses: np.ndarray) -> np.ndarray:
        """(E, E) bool: estimates whose poses (E, 4, 4) agree up to symmetry (the ADD
        criterion at ``dedup_fraction`` x diameter; see :class:`PipelineConfig`)."""
        X = transform_points(poses, self._dedup_points)  # (E, n, 3)
        Y = transform_points(poses[:, None], self._dedup_sym_points)  # (E, M, n, 3)
        d = np.linalg.norm(X[:, None, None] - Y[None], axis=-1).mean(axis=-1)  # (E, E, M)
        return d.min(axis=-1) < self.config.dedup_fraction * self.diameter

    def deduplicate(self, objects: list[ObjectPose], obs: SceneObservations, solver: Solver
                    ) -> list[ObjectPose]:
        """One estimate per physical object (``PipelineConfig.dedup``), best score first."""
        if len(objects) < 2:
            return objects
        order = sorted(range(len(objects)), key=lambda k: -objects[k].score)
        objects = [objects[k] for k in order]
        same = self.same_object(np.stack([o.T_world_obj for o in objects]))
        kept: list[ObjectPose] = []
        gone = np.zeros(len(objects), dtype=bool)
        for a, best in enumerate(objects):
            if gone[a]:
                continue
            dups = [b for b in range(a + 1, len(objects)) if same[a, b] and not gone[b]]
            gone[dups] = True
            if dups and self.config.dedup == "merge":
                support = dict(best.support)
                for b in dups:
                    for v, i in objects[b].support.items():
                        support.setdefault(v, i)
                if len(support) > len(best.support):
                    track_obs = self.track_keypoints(obs, support)
                    est = solver.estimate(track_obs, self.model_points,
                                          symmetries=self.symmetries)
                    score = self._score(est, track_obs) if est.success else 0.0
                    if est.success and score >= best.score:
                        best = ObjectPose(est.T_world_obj, score, support, est)
            kept.append(best)
        return kept

    def estimate(
        self,
        images: Sequence[np.ndarray],
        K: np.ndarray,
        T_cam_world: np.ndarray,
        context: DetectionContext | None = None,
    ) -> SceneEstimate:
        """All objects of this type in the scene: :meth:`observe` then :meth:`solve`."""
        return self.solve(self.observe(images, K, T_cam_world, context))


def obs_views(track_obs: MultiViewKeypoints) -> int:
    """Number of views in which a track has at least one visible keypoint."""
    return int(np.count_nonzero(track_obs.visible.any(axis=1)))
