"""GtDetector (masks, projection, simulated errors), the YOLO adapter's absence, configs."""


import numpy as np
import pytest
from hydra.utils import instantiate

from dkpmv.detection import Detection, DetectionContext, Detector, detections_to_arrays
from dkpmv.detection.gt import GtDetector, GtDetectorConfig
from dkpmv.detection.yolo import (
    YoloDetector,
    YoloDetectorConfig,
    YoloUnavailable,
    ultralytics_available,
)
from dkpmv.geometry.camera import make_intrinsics
from dkpmv.geometry.transforms import make_transform


def two_view_masks():
    m0 = np.zeros((60, 80), np.int32)
    m0[10:20, 5:15] = 3  # instance 3: columns 5..14, rows 10..19
    m0[30:50, 40:70] = 5
    m1 = np.zeros((60, 80), np.int32)
    m1[0:4, 0:4] = 3  # 16 px: below min_mask_pixels=20
    m1[20:40, 20:30] = 5
    return [m0, m1]


def test_boxes_from_masks_exact_with_ids_and_filters():
    masks = two_view_masks()
    images = [np.zeros((60, 80), np.uint8)] * 2
    ctx = DetectionContext(class_id=4, instance_ids=np.array([3, 5]), masks=masks)
    dets = GtDetector().detect(images, ctx)
    assert [len(d) for d in dets] == [2, 1]
    by_id = {d.gt_instance_id: d for d in dets[0]}
    np.testing.assert_allclose(by_id[3].box_xyxy, [4.5, 9.5, 14.5, 19.5])
    np.testing.assert_allclose(by_id[5].box_xyxy, [39.5, 29.5, 69.5, 49.5])
    assert all(d.class_id == 4 and d.score == 1.0 for d in dets[0])
    assert dets[1][0].gt_instance_id == 5
    # Visibility filter: instance 5 fully hidden in view 0 -> not detected there.
    ctx.visibility = np.array([[0.9, 0.9], [0.0, 0.8]])
    dets = GtDetector().detect(images, ctx)
    assert [d.gt_instance_id for d in dets[0]] == [3]
    boxes, scores, cls = detections_to_arrays(dets[0])
    assert boxes.shape == (1, 4) and scores.shape == (1,) and cls.tolist() == [4]


def test_boxes_from_projection_match_projected_corners():
    K = make_intrinsics(500.0, 500.0, 320.0, 240.0)[None]
    T_cw = np.eye(4)[None]
    verts = np.array([[x, y, z] for x in (-10, 10) for y in (-5, 5) for z in (0.0, 0.0)])
    T_wo = make_transform(
        np.repeat(np.eye(3)[None], 2, 0), np.array([[0, 0, 500.0], [5e3, 0, 500]])
    )
    ctx = DetectionContext(
        K=K, T_cam_world=T_cw, T_world_obj=T_wo, instance_ids=np.array([1, 2]), model_vertices=verts
    )
    dets = GtDetector(GtDetectorConfig(source="projection")).detect(
        [np.zeros((480, 640), np.uint8)], ctx
    )
    assert len(dets[0]) == 1  # instance 2 projects outside the image
    np.testing.assert_allclose(dets[0][0].box_xyxy, [310.0, 235.0, 330.0, 245.0])
    with pytest.raises(ValueError, match="model_vertices"):
        GtDetector(GtDetectorConfig(source="projection")).detect(
            [np.zeros((480, 640))], DetectionContext(instance_ids=np.array([1]))
        )
    with pytest.raises(ValueError, match="masks"):
        GtDetector(GtDetectorConfig(source="mask")).detect(
            [np.zeros((480, 640))], DetectionContext(instance_ids=np.array([1]))
        )
    with pytest.raises(ValueError, match="instance_ids"):
        GtDetector().detect([np.zeros((4, 4))], None)


def _grid_scene(n=30):
    mask = np.zeros((400, 600), np.int32)
    for k in range(n):
        r, c = divmod(k, 6)
        mask[r * 80 + 10 : r * 80 + 60, c * 100 + 10 : c * 100 + 80] = k + 1
    return mask, np.arange(1, n + 1)


def test_simulated_errors_are_seeded_and_have_the_configured_rates():
    mask, ids = _grid_scene()
    images = [np.zeros(mask.shape, np.uint8)] * 20
    cfg = GtDetectorConfig(
        jitter_scale=0.1,
        jitter_shift=0.05,
        miss_rate=0.2,
        false_positive_rate=2.0,
        true_score_range=(0.6, 1.0),
        seed=3,
    )
    ctx = DetectionContext(instance_ids=ids, masks=[mask] * 20, seed=11)
    a = GtDetector(cfg).detect(images, ctx)
    b = GtDetector(cfg).detect(images, ctx)
    assert all(
        np.array_equal(x.box_xyxy, y.box_xyxy) for va, vb in zip(a, b) for x, y in zip(va, vb)
    )
    ctx.seed = 12
    c = GtDetector(cfg).detect(images, ctx)
    assert any(len(x) != len(y) for x, y in zip(a, c)) or any(
        not np.array_equal(x[0].box_xyxy, y[0].box_xyxy) for x, y in zip(a, c)
    )
    true = [d for v in a for d in v if d.gt_instance_id is not None]
    false = [d for v in a for d in v if d.gt_instance_id is None]
    assert 0.7 < len(true) / (20 * len(ids)) < 0.9  # miss rate 0.2
    assert 20 <= len(false) <= 65  # Poisson(2) per view over 20 views
    assert all(0.6 <= d.score <= 1.0 for d in true) and all(0.2 <= d.score <= 0.8 for d in false)
    for v in a:
        assert [d.score for d in v] == sorted((d.score for d in v), reverse=True)
    # Jittered boxes stay close to the exact ones (IoU > 0.5).
    exact = {d.gt_instance_id: d.box_xyxy for d in GtDetector().detect(images[:1], ctx)[0]}
    for d in (d for d in a[0] if d.gt_instance_id is not None):
        e = exact[d.gt_instance_id]
        lt, rb = np.maximum(d.box_xyxy[:2], e[:2]), np.minimum(d.box_xyxy[2:], e[2:])
        inter = np.prod(np.clip(rb - lt, 0, None))
        union = np.prod(e[2:] - e[:2]) + np.prod(d.box_xyxy[2:] - d.box_xyxy[:2]) - inter
        assert inter / union > 0.5


def test_detection_validation_and_protocol():
    with pytest.raises(ValueError, match="box_xyxy"):
        Detection(np.array([5.0, 5.0, 4.0, 9.0]), 0, 0.5)
    with pytest.raises(ValueError, match="miss_rate"):
        GtDetectorConfig(miss_rate=1.5)
    assert isinstance(GtDetector(), Detector)


def test_gt_config_instantiates(compose_detector):
    det = instantiate(compose_detector("gt"))
    assert isinstance(det, GtDetector) and det.name == "gt"
    assert det.config == GtDetectorConfig()


@pytest.mark.skipif(ultralytics_available(), reason="ultralytics is installed")
def test_yolo_adapter_explains_missing_ultralytics(compose_detector):
    with pytest.raises(YoloUnavailable, match="ultralytics"):
        YoloDetector(YoloDetectorConfig(weights="best.pt"))
    cfg = compose_detector("yolo", "detector.config.weights=best.pt")
    with pytest.raises(Exception, match="ultralytics"):
        instantiate(cfg)


@pytest.mark.skipif(not ultralytics_available(), reason="ultralytics not installed (extra yolo)")
def test_yolo_adapter_requires_weights_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="weights"):
        YoloDetector(YoloDetectorConfig(weights=str(tmp_path / "missing.pt")))


def test_context_from_scene_one_rule_for_masks_and_visibility():
    """DetectionContext.from_scene: masks when any view has one (per-view None kept),
    visibility (G, V) with NaN where a view gives none, the object's class and vertices."""
    from types import SimpleNamespace

    masks = two_view_masks()
    vis = [{3: 0.9}, {3: 0.2, 5: 0.8}]
    scene = SimpleNamespace(
        instances=[SimpleNamespace(instance_id=3), SimpleNamespace(instance_id=5)],
        views=[SimpleNamespace(load_mask=lambda m=m: m, visibility=v)
               for m, v in zip(masks, vis)],
        K=np.zeros((2, 3, 3)), T_cam_world=np.zeros((2, 4, 4)), T_world_obj=np.zeros((2, 4, 4)))
    obj = SimpleNamespace(obj_id=4, mesh=SimpleNamespace(vertices=np.ones((5, 3))))
    ctx = DetectionContext.from_scene(scene, obj, seed=7)
    assert ctx.instance_ids.tolist() == [3, 5] and ctx.seed == 7 and ctx.class_id == 3
    assert ctx.visibility.shape == (2, 2) and np.isnan(ctx.visibility[1, 0])
    assert ctx.model_vertices.shape == (5, 3) and ctx.extra == {}
    dets = GtDetector().detect([np.zeros((60, 80))] * 2, ctx)
    assert [sorted(d.gt_instance_id for d in v) for v in dets] == [[3, 5], [5]]
    no_masks = SimpleNamespace(**{**vars(scene), "instances": [], "views": [
        SimpleNamespace(load_mask=lambda: None, visibility={}) for _ in range(2)]})
    empty = DetectionContext.from_scene(no_masks, obj)
    assert empty.masks is None and empty.visibility.shape == (0, 2)


class _Arr:
    """Stands in for a torch tensor: ``.cpu().numpy()``."""

    def __init__(self, a):
        self.a = np.asarray(a)

    def cpu(self):
        return self

    def numpy(self):
        return self.a


class _FakeUltralytics:
    """``YOLO``'s ``names`` and ``predict`` with fixed boxes (pixel-edge xyxy) per image."""

    def __init__(self, names, boxes, cls, conf):
        self.names, self.seen = names, []
        self.result = type("R", (), {})()
        self.result.boxes = type(
            "B", (), {"xyxy": _Arr(boxes), "cls": _Arr(cls), "conf": _Arr(conf)}
        )()

    def predict(self, batch, **kwargs):
        self.seen.append((batch, kwargs))
        return [self.result for _ in batch]


def _yolo_with(model, **config):
    det = YoloDetector.__new__(YoloDetector)  # no ultralytics, no weights file
    det.config, det.name, det.model = YoloDetectorConfig(**config), "yolo", model
    return det


def test_yolo_adapter_classes_boxes_and_single_class_models():
    boxes = [[10.0, 20.0, 30.0, 40.0], [0.0, 0.0, 5.0, 5.0], [50.0, 50.0, 60.0, 70.0]]
    gray = np.zeros((8, 6), np.uint8)
    rgb = np.zeros((8, 6, 3), np.uint8)
    rgb[..., 0] = 255  # red: the BGR image Ultralytics gets has it in channel 2
    ctx = DetectionContext(class_id=3)
    # Multi-class model (the every-object export): class ids kept, others filtered out.
    multi = _FakeUltralytics(dict(enumerate("abcdefg")), boxes, [3, 1, 3], [0.5, 0.9, 0.8])
    (view,) = _yolo_with(multi, weights="x.pt", imgsz=640, device="cpu").detect([gray], ctx)
    assert [d.score for d in view] == [0.8, 0.5] and all(d.class_id == 3 for d in view)
    np.testing.assert_allclose(view[1].box_xyxy, [9.5, 19.5, 29.5, 39.5])  # edge -> centre px
    assert all(d.gt_instance_id is None for d in view)
    batch, kwargs = multi.seen[0]
    assert batch[0].shape == (8, 6, 3) and kwargs["imgsz"] == 640 and kwargs["device"] == "cpu"
    assert len(_yolo_with(multi).detect([gray], ctx)[0]) == 2
    assert len(_yolo_with(multi, filter_class=False).detect([gray], ctx)[0]) == 3
    # One-class model (single_cls, "item" = 0): every box is the scene's object.
    single = _FakeUltralytics({0: "item"}, boxes, [0, 0, 0], [0.5, 0.9, 0.8])
    views = _yolo_with(single).detect([gray, rgb], ctx)
    assert [len(v) for v in views] == [3, 3]
    assert all(d.class_id == 3 for v in views for d in v)
    assert [d.score for d in views[0]] == [0.9, 0.8, 0.5]
    assert single.seen[0][0][1][0, 0].tolist() == [0, 0, 255]  # RGB -> BGR
    assert all(d.class_id == 0 for d in _yolo_with(single).detect([gray])[0])  # no context
