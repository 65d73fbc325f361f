"""The detector interface: per-view 2D boxes with class and score.

A detector maps the V images of a scene to V lists of :class:`Detection`. Boxes are xyxy
image pixels with continuous extents (pixel centres at integers, so a full image spans
[-0.5, W - 0.5] x [-0.5, H - 0.5]; see :mod:`dkpmv.data.boxes`). Class ids are the BOP
object ids minus one (``OBJECT_NAMES`` order: tube_fitting = 0 ... dsub_connector = 6), the
class order :mod:`dkpmv.detection.yolo_export` writes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["DETECTION_ORIGINS", "Detection", "DetectionContext", "Detector", "detections_to_arrays"]

#: Where a :class:`Detection` comes from.
DETECTION_ORIGINS = ("detector", "completion")


@dataclass(frozen=True)
class Detection:
    """One detected instance in one view.

    Fields:
        box_xyxy: (4,) float64 (x1, y1, x2, y2), image pixels.
        class_id: object class (BOP obj_id - 1).
        score: confidence in [0, 1].
        gt_instance_id: ground-truth instance id when known (simulated detectors; lets the
            evaluation score the multi-view matching), None for false positives and for
            real detectors.
        origin: ``"detector"``, or ``"completion"`` for a box the pipeline placed at a
            track's projection in a view the detector missed it in
            (:mod:`dkpmv.matching.completion`; detection metrics leave those out).
    """

    box_xyxy: np.ndarray
    class_id: int
    score: float
    gt_instance_id: int | None = None
    origin: str = "detector"

    def __post_init__(self) -> None:
        box = np.asarray(self.box_xyxy, dtype=np.float64).reshape(-1)
        if box.shape != (4,) or not np.all(np.isfinite(box)):
            raise ValueError(f"Detection.box_xyxy: expected 4 finite floats, got {box}")
        if box[2] <= box[0] or box[3] <= box[1]:
            raise ValueError(f"Detection.box_xyxy: expected x2 > x1 and y2 > y1, got {box}")
        if self.origin not in DETECTION_ORIGINS:
            raise ValueError(f"Detection.origin: expected one of {DETECTION_ORIGINS}, got "
                             f"{self.origin!r}")
        object.__setattr__(self, "box_xyxy", box)


@dataclass
class DetectionContext:
    """What a scene offers a detector besides its images (ground truth only for simulation).

    Fields:
        class_id: the object class searched for (BOP obj_id - 1); detectors return only it.
        K: (V, 3, 3) intrinsics; T_cam_world: (V, 4, 4) world -> camera.
        T_world_obj: (G, 4, 4) ground-truth poses, mm (None on unlabelled data).
        instance_ids: (G,) ids of those instances (``Object_<id>``).
        masks: per view an (H, W) int instance-mask or None.
        mask_ids: (G,) value of each instance in the masks (defaults to ``instance_ids``;
            synthetic frames store a separate ``mask_id``).
        visibility: (G, V) visibility fractions, NaN = unknown.
        model_vertices: (P, 3) mesh vertices (object frame, mm) for projected boxes.
        seed: per-scene seed, combined with the detector's own, for simulated noise.
        extra: source-specific extras (``depths``: per view (H, W) mm or None).
    """

    class_id: int = 0
    K: np.ndarray | None = None
    T_cam_world: np.ndarray | None = None
    T_world_obj: np.ndarray | None = None
    instance_ids: np.ndarray | None = None
    masks: Sequence[np.ndarray | None] | None = None
    mask_ids: np.ndarray | None = None
    visibility: np.ndarray | None = None
    model_vertices: np.ndarray | None = None
    seed: int = 0
    extra: dict = field(default_factory=dict)

    @classmethod
    def from_scene(cls, scene, obj, seed: int = 0, load_depth: bool = False
                   ) -> DetectionContext:
        """The ground truth of a (view-selected) ``dkpmv.data.robi.RobiScene`` of object
        ``obj`` (an ``ObjectModel``): the one builder of a scene's context (simulated
        detectors, the keypoint oracle, the evaluation).

        The rule: ``masks`` is the per-view list (None where a view has no mask) when any
        view has an instance mask, else None (projected boxes); ``visibility`` is always
        (G, V), NaN where a view's file gives no score (G may be 0); ``model_vertices`` are
        the object's mesh vertices (mm). ``load_depth`` puts the views' depth images (mm,
        None where a view has none) in ``extra["depths"]`` (the oracle's occlusion test).
        """
        ids = np.array([inst.instance_id for inst in scene.instances], dtype=np.int64)
        masks = [v.load_mask() for v in scene.views]
        visibility = np.full((len(ids), len(scene.views)), np.nan)
        for v, view in enumerate(scene.views):
            for g, i in enumerate(ids.tolist()):
                if i in view.visibility:
                    visibility[g, v] = float(view.visibility[i])
        extra = {"depths": [v.load_depth() for v in scene.views]} if load_depth else {}
        return cls(
            class_id=int(obj.obj_id) - 1,
            K=scene.K,
            T_cam_world=scene.T_cam_world,
            T_world_obj=scene.T_world_obj,
            instance_ids=ids,
            masks=masks if any(m is not None for m in masks) else None,
            visibility=visibility,
            model_vertices=np.asarray(obj.mesh.vertices, dtype=np.float64),
            seed=int(seed),
            extra=extra,
        )


@runtime_checkable
class Detector(Protocol):
    """Anything with ``detect(images, context) -> per-view lists of Detection``."""

    def detect(
        self, images: Sequence[np.ndarray], context: DetectionContext | None = None
    ) -> list[list[Detection]]: ...


def detections_to_arrays(
    detections: Sequence[Detection],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes (M, 4), scores (M,) and class ids (M,) of one view's detections."""
    if not detections:
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64)
    return (
        np.stack([d.box_xyxy for d in detections]),
        np.array([d.score for d in detections], dtype=np.float64),
        np.array([d.class_id for d in detections], dtype=np.int64),
    )
