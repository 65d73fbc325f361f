"""LearnedDetector (dkpmv/detection/learned.py): weights resolution and errors, the Detector
protocol on a checkpoint, resolution mapping, ground-truth ids and scoring helpers."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from dkpmv.detection import Detection, DetectionContext, Detector
from dkpmv.detection.centernet import (
    CenterNet,
    CenterNetConfig,
    CenterNetOutput,
    PreprocessConfig,
    checkpoint_entries,
    decode_output,
    encode_targets,
    flip_input,
    merge_flipped,
)
from dkpmv.detection.learned import (
    LearnedDetector,
    LearnedDetectorConfig,
    accumulate_detections,
    assign_gt_instance_ids,
    benchmark_detector,
    resolve_weights,
    view_ground_truth,
)
from dkpmv.eval.detection_metrics import DetectionAccumulator
from dkpmv.io import atomic_torch_save

MICRO = CenterNetConfig(stem_width=8, widths=(8, 8, 8, 8), depths=(1, 1, 1, 1),
                        kernel_size=3, fpn_width=8, head_width=8)
GEAR = 3  # class id of gear (BOP obj_id 4)


def _write_checkpoint(path: Path, class_id: int = GEAR, name: str = "gear") -> Path:
    torch.manual_seed(0)
    net = CenterNet(MICRO)
    return atomic_torch_save(
        checkpoint_entries(net, PreprocessConfig(train_width=64), name, class_id), path)


@pytest.fixture
def zoo(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("DKPMV_WEIGHTS", str(tmp_path))
    _write_checkpoint(tmp_path / "detector_gear.pt")
    return tmp_path


def test_detects_through_the_protocol_on_a_checkpoint(zoo):
    det = LearnedDetector(LearnedDetectorConfig(weights="pretrained", score_threshold=0.0,
                                                top_k=5, device="cpu"))
    assert isinstance(det, Detector) and det.name == "learned"
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (48, 64), dtype=np.uint8),
              rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)]
    out = det.detect(images, DetectionContext(class_id=GEAR))
    assert len(out) == 2 and all(1 <= len(v) <= 5 for v in out)
    for view in out:
        assert all(isinstance(d, Detection) and d.class_id == GEAR and d.gt_instance_id is None
                   for d in view)
        scores = [d.score for d in view]
        assert scores == sorted(scores, reverse=True)
        b = np.stack([d.box_xyxy for d in view])
        assert b[:, :2].min() >= -0.5 and b[:, 2].max() <= 63.5 and b[:, 3].max() <= 47.5
    # the cached network serves the next call; another object's scene is refused
    assert det.network(GEAR) is det.network(GEAR)
    with pytest.raises(FileNotFoundError, match="detector_zigzag.pt"):
        det.detect(images, DetectionContext(class_id=4))


def test_weights_errors_name_the_file(tmp_path, zoo):
    with pytest.raises(FileNotFoundError, match=r"nothere\.pt.*train_detector\.py"):
        LearnedDetector(LearnedDetectorConfig(weights=str(tmp_path / "nothere.pt")))
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt.pt"):
        LearnedDetector(LearnedDetectorConfig(weights=str(bad)))
    other = atomic_torch_save({"model": {}}, tmp_path / "keypoints.pt")
    with pytest.raises(ValueError, match="keypoints.pt: not a detector checkpoint"):
        LearnedDetector(LearnedDetectorConfig(weights=str(other)))
    with pytest.raises(ValueError, match="needs the object"):
        resolve_weights("pretrained", None)
    assert resolve_weights("pretrained", GEAR) == zoo / "detector_gear.pt"
    assert resolve_weights(str(zoo / "detector_{object}.pt"), GEAR) == zoo / "detector_gear.pt"
    wrong = _write_checkpoint(tmp_path / "zig.pt", class_id=4, name="zigzag")
    det = LearnedDetector(LearnedDetectorConfig(weights=str(wrong), device="cpu"))
    with pytest.raises(ValueError, match="zig.pt: trained for object 'zigzag'"):
        det.detect([np.zeros((32, 32), np.uint8)], DetectionContext(class_id=GEAR))


def test_hydra_config_instantiates_lazily(zoo, compose_detector):
    node = compose_detector("learned")
    det = instantiate(node)
    assert isinstance(det, LearnedDetector) and det.config.weights == "pretrained"
    assert node.name == "learned"
    out = det.detect([np.zeros((64, 64), np.uint8)], DetectionContext(class_id=GEAR))
    assert len(out) == 1


class _Oracle(torch.nn.Module):
    """Stands in for the network: the perfect outputs of fixed boxes (network px). The
    boxes do not move with the image, so detectors around it run without the flip test
    (whose own tests mirror the boxes for the mirrored pass)."""

    def __init__(self, boxes: np.ndarray) -> None:
        super().__init__()
        self.config = MICRO
        self.boxes = boxes
        self.seen: list[tuple[int, ...]] = []

    def fuse(self):
        return self

    def forward(self, x):
        self.seen.append(tuple(x.shape))
        t = encode_targets(self.boxes, (x.shape[-1], x.shape[-2]), MICRO)
        heat = torch.logit(torch.from_numpy(np.clip(t.heatmap, 1e-4, 1 - 1e-4)))
        rep = (lambda a: torch.from_numpy(a)[None].repeat(x.shape[0], *([1] * a.ndim)))
        return CenterNetOutput(heatmap=heat[None].repeat(x.shape[0], 1, 1, 1),
                               size=rep(t.size), offset=rep(t.offset))


def test_views_of_another_resolution_are_resized_and_boxes_mapped_back():
    net_boxes = np.array([[4.5, 8.5, 20.5, 30.5], [30.0, 2.0, 60.0, 20.0]])
    oracle = _Oracle(net_boxes)
    det = LearnedDetector.from_model(oracle, PreprocessConfig(train_width=64), GEAR,
                                     LearnedDetectorConfig(device="cpu", score_threshold=0.5,
                                                           flip_test=False))
    out = det.detect([np.zeros((128, 128), np.uint8)] * 2, DetectionContext(class_id=GEAR))
    assert oracle.seen == [(2, 1, 64, 64)]  # resized 2x down, one batch of both views
    got = np.stack(sorted((d.box_xyxy for d in out[0]), key=lambda b: b[0]))
    np.testing.assert_allclose(got, (net_boxes + 0.5) * 2 - 0.5, atol=1e-4)
    # input_scale overrides the automatic factor
    oracle.seen.clear()
    det = LearnedDetector.from_model(oracle, PreprocessConfig(train_width=64), GEAR,
                                     LearnedDetectorConfig(device="cpu", input_scale=1.0,
                                                           flip_test=False))
    det.detect([np.zeros((64, 96), np.uint8)], DetectionContext(class_id=GEAR))
    assert oracle.seen == [(1, 1, 64, 96)]


def _mirrored(boxes: np.ndarray, width: int) -> np.ndarray:
    """xyxy boxes of the left-right mirrored image (pixel x -> width - 1 - x)."""
    return np.stack([width - 1 - boxes[:, 2], boxes[:, 1], width - 1 - boxes[:, 0],
                     boxes[:, 3]], axis=1)


def test_flip_test_maps_the_mirrored_pass_back_onto_the_image():
    """A network that sees the boxes where they are in each pass (the oracle: the mirrored
    boxes in the mirrored input) gives back exactly the boxes; the padding stays out."""
    width = 120  # padded to 128: the last two output cells are padding
    boxes = np.array([[4.5, 8.5, 20.5, 30.5], [70.0, 2.0, 110.0, 20.0]])
    plain, mirror = _Oracle(boxes), _Oracle(_mirrored(boxes, width))
    x = torch.rand(1, 1, 64, 128)
    flipped = flip_input(x, width)
    assert torch.equal(flipped[..., :width], x[..., :width].flip(-1))
    assert torch.equal(flipped[..., width:], x[..., width:])
    merged = merge_flipped(plain(x), mirror(flipped), width)
    np.testing.assert_allclose(torch.sigmoid(merged.heatmap).numpy(),
                               torch.sigmoid(plain(x).heatmap).numpy(), atol=1e-6)
    got = decode_output(merged, score_threshold=0.5, image_size=(width, 64))[0].boxes
    np.testing.assert_allclose(got[np.argsort(got[:, 0])], boxes, atol=1e-4)
    with pytest.raises(ValueError, match="multiple of the output stride"):
        merge_flipped(plain(x), mirror(flipped), 122)


def test_flip_test_scores_are_mirror_invariant():
    """With the flip test the centre heatmap of a mirrored view is the mirror of the
    view's, for any network: the same peaks, the same scores."""
    torch.manual_seed(3)
    net = CenterNet(MICRO).eval()
    cfg = LearnedDetectorConfig(device="cpu", score_threshold=0.0, top_k=20, nms_iou=None)
    plain = LearnedDetector.from_model(net, PreprocessConfig(train_width=96), GEAR,
                                       dataclasses.replace(cfg, flip_test=False))
    det = LearnedDetector.from_model(net, PreprocessConfig(train_width=96), GEAR,
                                     dataclasses.replace(cfg, flip_test=True))
    image = np.random.default_rng(0).integers(0, 255, (64, 96), dtype=np.uint8)
    ctx = DetectionContext(class_id=GEAR)
    a, b = (det.detect([im], ctx)[0] for im in (image, image[:, ::-1].copy()))
    np.testing.assert_allclose([d.score for d in a], [d.score for d in b], atol=1e-5)
    p, q = (plain.detect([im], ctx)[0] for im in (image, image[:, ::-1].copy()))
    assert not np.allclose([d.score for d in p], [d.score for d in q], atol=1e-5)


def _scene():
    """Two views 64x64; instance 7 and 9 (mask ids 7, 9), 9 hardly visible in view 0."""
    m0 = np.zeros((64, 64), np.int32)
    m0[10:30, 10:30] = 7
    m0[40:50, 40:60] = 9
    m1 = np.zeros((64, 64), np.int32)
    m1[0:20, 30:60] = 9
    ctx = DetectionContext(class_id=GEAR, instance_ids=np.array([7, 9]), masks=[m0, m1],
                           visibility=np.array([[0.9, 0.0], [0.2, 0.95]]))
    return ctx, [np.zeros((64, 64), np.uint8)] * 2


def test_ground_truth_assignment_and_scoring():
    ctx, images = _scene()
    gt = view_ground_truth(ctx, images)
    assert gt[0].instance_ids.tolist() == [7, 9] and gt[1].instance_ids.tolist() == [9]
    np.testing.assert_allclose(gt[0].boxes[0], [9.5, 9.5, 29.5, 29.5])
    np.testing.assert_allclose(gt[0].visibility, [0.9, 0.2])
    dets = [[Detection([10, 10, 30, 30], GEAR, 0.9), Detection([0, 50, 8, 60], GEAR, 0.8),
             Detection([39.5, 39.5, 59.5, 49.5], GEAR, 0.4)],
            [Detection([30, 0, 60, 20], GEAR, 0.7), Detection([31, 1, 60, 20], GEAR, 0.6)]]
    labelled = assign_gt_instance_ids(dets, ctx, images)
    assert [d.gt_instance_id for d in labelled[0]] == [7, None, 9]
    assert [d.gt_instance_id for d in labelled[1]] == [9, None]  # the duplicate gets none
    assert [d.score for d in labelled[0]] == [0.9, 0.8, 0.4]
    # sizes instead of images give the same ground truth
    by_size = assign_gt_instance_ids(dets, ctx, [(64, 64), (64, 64)])
    assert [[d.gt_instance_id for d in v] for v in by_size] == [[7, None, 9], [9, None]]
    acc = DetectionAccumulator(score_threshold=0.5)
    views = accumulate_detections(acc, dets, ctx, images)
    # view 0: instance 9 (visibility 0.2) is an ignore region: TP, FP, ignored -> AP 1;
    # view 1: TP then a duplicate FP -> AP 1
    assert [v.ap50 for v in views] == [1.0, 1.0]
    # pooled ranking: 0.9 TP, 0.8 FP, 0.7 TP, 0.6 FP over 2 objects -> 1/2 + 1/2 * 2/3
    s = acc.summary()
    assert s.num_valid == 2 and s.recall == 1.0 and s.num_fp == 2
    assert s.ap50 == pytest.approx(5 / 6) and s.mean_view_ap50 == 1.0
    with pytest.raises(ValueError, match="detections: expected 2 views"):
        assign_gt_instance_ids(dets[:1], ctx, images)


def test_assign_gt_ids_switch_in_detect():
    ctx, images = _scene()
    oracle = _Oracle(np.array([[9.5, 9.5, 29.5, 29.5]]))
    det = LearnedDetector.from_model(oracle, PreprocessConfig(train_width=64), GEAR,
                                     LearnedDetectorConfig(device="cpu", assign_gt_ids=True,
                                                           flip_test=False))
    out = det.detect(images, ctx)
    assert [d.gt_instance_id for d in out[0]] == [7] and out[1][0].gt_instance_id is None


def test_benchmark_reports_ms_per_view():
    torch.manual_seed(0)
    det = LearnedDetector.from_model(CenterNet(MICRO), PreprocessConfig(train_width=64), GEAR,
                                     LearnedDetectorConfig(device="cpu"))
    t = benchmark_detector(det, views=2, image_size=(64, 64), iterations=2, warmup=1)
    assert t.ms_per_view > 0 and t.cpu_ms_per_view > 0 and t.views == 2
    assert t.image_size == (64, 64) and t.threads == 1


def test_benchmark_command_line_takes_the_flip_test(capsys):
    from dkpmv.detection.learned import _main

    _main(["--views", "1", "--size", "64", "64", "--iterations", "1", "--flip-test"])
    assert "flip test on" in capsys.readouterr().out
    _main(["--views", "1", "--size", "64", "64", "--iterations", "1", "--no-flip-test"])
    assert "flip test off" in capsys.readouterr().out
