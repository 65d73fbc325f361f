"""Adapter for an Ultralytics YOLO11 detector (optional extra ``yolo``).

Train one on the synthetic set written by ``scripts/export_yolo.py`` (class = BOP obj_id - 1),
e.g. ``yolo detect train data=<out>/data.yaml model=yolo11s.pt imgsz=1280``, then point
``configs/detector/yolo.yaml`` at the weights. A model with one class (trained with
``single_cls=True`` on one object's export, as ``scripts/yolo_recipe.sh`` does) calls it class
0 ("item"): its boxes are given the scene's class (``DetectionContext.class_id``), so the class
filter keeps them. ``ultralytics`` is imported lazily, when the detector is built; without it
:class:`YoloDetector` raises :class:`YoloUnavailable`, whose message says how to install it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dkpmv.detection.base import Detection, DetectionContext

__all__ = ["YoloDetectorConfig", "YoloDetector", "YoloUnavailable", "ultralytics_available"]

INSTALL_HINT = (
    "the YOLO detector needs the optional package 'ultralytics' (pip install 'dkpmv[yolo]' "
    "or pip install ultralytics); use detector=gt to run without it"
)


class YoloUnavailable(ImportError):
    """Raised when the ``ultralytics`` package is not installed."""


def ultralytics_available() -> bool:
    """Whether ``import ultralytics`` would succeed (without importing it)."""
    import importlib.util

    return importlib.util.find_spec("ultralytics") is not None


@dataclass(frozen=True)
class YoloDetectorConfig:
    """Fields of configs/detector/yolo.yaml.

    Fields:
        weights: trained weights (``best.pt``).
        conf: confidence threshold; iou: NMS IoU threshold; max_det: boxes per image.
        imgsz: inference size (px, long side).
        device: ``"cpu"``, ``"0"``, ... or None (Ultralytics picks CUDA when present).
        filter_class: keep only boxes of ``DetectionContext.class_id`` (a one-class model's
            boxes are of that class).
    """

    weights: str = ""
    conf: float = 0.25
    iou: float = 0.7
    imgsz: int = 1280
    max_det: int = 300
    device: str | None = None
    filter_class: bool = True


class YoloDetector:
    """Ultralytics YOLO behind the :class:`~dkpmv.detection.base.Detector` interface."""

    def __init__(self, config: YoloDetectorConfig | None = None, name: str = "yolo") -> None:
        self.config = config or YoloDetectorConfig()
        self.name = name
        try:
            from ultralytics import YOLO
        except ImportError as err:
            raise YoloUnavailable(INSTALL_HINT) from err
        weights = Path(self.config.weights)
        if not self.config.weights or not weights.is_file():
            raise FileNotFoundError(
                f"YoloDetectorConfig.weights: {self.config.weights!r} is not a file; train a "
                "model on the export of scripts/export_yolo.py and set detector.config.weights"
            )
        self.model = YOLO(str(weights))

    def detect(
        self, images: Sequence[np.ndarray], context: DetectionContext | None = None
    ) -> list[list[Detection]]:
        """Per view, the detections (sorted by score). Images: (H, W) gray or (H, W, 3) RGB."""
        cfg = self.config
        # Ultralytics takes numpy images as BGR (OpenCV order).
        batch = [
            np.repeat(im[..., None], 3, axis=2)
            if im.ndim == 2
            else np.ascontiguousarray(im[..., ::-1])
            for im in (np.asarray(i) for i in images)
        ]
        results = self.model.predict(
            batch,
            conf=cfg.conf,
            iou=cfg.iou,
            imgsz=cfg.imgsz,
            max_det=cfg.max_det,
            device=cfg.device,
            verbose=False,
        )
        # A one-class (single_cls) model detects the object it was trained on, whose BOP
        # class its own class 0 does not know: its boxes are the scene's class.
        single_class = len(getattr(self.model, "names", None) or {}) == 1
        out = []
        for r in results:
            boxes = r.boxes.xyxy.cpu().numpy().astype(np.float64)
            cls = r.boxes.cls.cpu().numpy().astype(np.int64)
            if single_class:
                cls = np.full_like(cls, 0 if context is None else context.class_id)
            conf = r.boxes.conf.cpu().numpy().astype(np.float64)
            # Ultralytics boxes use pixel-edge coordinates [0, W]; ours put centres at integers.
            boxes = boxes - 0.5
            dets = [
                Detection(b, int(c), float(s))
                for b, c, s in zip(boxes, cls, conf)
                if b[2] > b[0]
                and b[3] > b[1]
                and not (cfg.filter_class and context is not None and c != context.class_id)
            ]
            out.append(sorted(dets, key=lambda d: -d.score))
        return out
