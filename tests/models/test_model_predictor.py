"""Predictor: crops made as in training, crop px -> image px, checkpoints (contract 5)."""

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from model_helpers import random_keypoints, small_config

from dkpmv.geometry.crop import crop_window_from_box
from dkpmv.models import (
    KeypointNetOutput,
    KeypointNetSAT,
    KeypointPredictor,
    model_checkpoint_entries,
)


@dataclass
class _Crop:  # stand-in for the data helper's CropConfig dataclass
    crop_size: int = 64
    enlarge: float = 1.25


def _model(seed: int = 0) -> KeypointNetSAT:
    torch.manual_seed(seed)
    cfg = small_config()
    return KeypointNetSAT(cfg, random_keypoints(cfg.num_keypoints, seed))


def _fake_forward(model: KeypointNetSAT):
    """Every keypoint at the brightest pixel of the crop; ROI prob alternating 0.9 / 0.1."""
    n = model.num_keypoints

    def forward(images, teacher_codes=None):
        b, _, s, _ = images.shape
        flat = images[:, 0].reshape(b, -1).argmax(dim=1)
        uv = torch.stack([flat % s, flat // s], dim=-1).float()  # (B, 2) (u, v)
        roi = torch.tensor([2.197, -2.197]).repeat(n // 2)[None].expand(b, n)
        return KeypointNetOutput(
            roi_logits=roi, bit_logits=torch.zeros(b, n, 2, model.config.levels),
            keypoints_crop=uv[:, None, :].expand(b, n, 2), confidence=torch.sigmoid(roi),
            mask_logits=None, bits=torch.zeros(b, n, 2, model.config.levels), sample_points=[],
        )

    return forward


@pytest.mark.parametrize("rgb", [False, True])
def test_predict_maps_crop_pixels_back_to_image(monkeypatch, rgb):
    model = _model()
    monkeypatch.setattr(model, "forward", _fake_forward(model))
    pred = KeypointPredictor(model, crop_size=64, enlarge=1.5, device="cpu", batch_size=2)
    h, w = 240, 320
    image = np.zeros((h, w, 3) if rgb else (h, w), np.uint8)
    dots = np.array([[40, 50], [200, 120], [301, 30], [150, 200], [10, 225]])
    boxes = []
    for (u, v), side in zip(dots, [30, 60, 16, 90, 12]):
        image[v, u] = 255
        off = np.array([-0.3, 0.2]) * side  # dot not at the box centre
        boxes.append([u + off[0] - side / 2, v + off[1] - side / 2,
                      u + off[0] + side / 2, v + off[1] + side / 2])
    boxes = np.array(boxes)
    out = pred.predict(image, boxes)
    m, n = len(boxes), model.num_keypoints
    assert out.keypoints.shape == (m, n, 2) and out.visible.shape == (m, n)
    assert out.roi_prob.shape == out.confidence.shape == (m, n)
    # Reading back the brightest crop pixel lands within one image pixel of the dot.
    err = np.abs(out.keypoints - dots[:, None, :].astype(float))
    assert err.max() <= 1.0, err.max()
    # Exactly the CropWindow map of the predicted crop pixels.
    for i, box in enumerate(boxes):
        win = crop_window_from_box(box, 64, 1.5)
        np.testing.assert_allclose(out.keypoints[i], win.crop_to_image(out.keypoints_crop[i]))
        np.testing.assert_allclose(out.windows[i], win.as_array())
    np.testing.assert_array_equal(out.visible, out.roi_prob > 0.5)
    assert out.visible[:, 0].all() and not out.visible[:, 1].any()


def test_predict_crops_and_empty_input():
    model = _model().eval()
    pred = KeypointPredictor(model, 64, device="cpu")
    rng = np.random.default_rng(0)
    crops = rng.integers(0, 255, size=(3, 64, 64), dtype=np.uint8)
    in_crop = pred.predict_crops(crops)
    with torch.no_grad():
        from dkpmv.data.image_ops import to_network_input
        ref = model(torch.from_numpy(to_network_input(crops)))
    np.testing.assert_allclose(in_crop.keypoints, ref.keypoints_crop.numpy())
    np.testing.assert_allclose(in_crop.confidence, ref.confidence.numpy(), rtol=1e-6)
    empty = pred.predict(np.zeros((50, 60), np.uint8), np.zeros((0, 4)))
    assert empty.keypoints.shape == (0, model.num_keypoints, 2) and len(empty) == 0
    with pytest.raises(ValueError, match="boxes"):
        pred.predict(np.zeros((50, 60), np.uint8), np.zeros((4,)))
    with pytest.raises(ValueError, match="crops"):
        pred.predict_crops(np.zeros((2, 32, 32), np.uint8))
    with pytest.raises(ValueError, match="crop_size"):
        KeypointPredictor(model, 128)


def test_checkpoint_round_trip(tmp_path):
    model = _model(seed=3)
    # Train-mode steps so BN statistics differ from their defaults.
    model.train()
    with torch.no_grad():
        model(torch.randn(4, 3, 64, 64))
    model.eval()
    ckpt = model_checkpoint_entries(model, "gear", _Crop())
    ckpt.update(step=7, optimizer={}, config={})
    # A DDP-style prefix must load too.
    ckpt["model"] = {f"module.{k}": v for k, v in ckpt["model"].items()}
    path = tmp_path / "last.pt"
    torch.save(ckpt, path)
    loaded = KeypointPredictor.from_checkpoint(path, device="cpu")
    assert loaded.object_name == "gear" and loaded.enlarge == 1.25
    assert loaded.model.config == model.config
    np.testing.assert_allclose(loaded.keypoints_3d, model.keypoints_3d.double().numpy())
    image = np.random.default_rng(1).integers(0, 255, (120, 160), dtype=np.uint8)
    boxes = np.array([[20.0, 30, 70, 90], [100, 10, 150, 50]])
    direct = KeypointPredictor(model, 64, enlarge=1.25, device="cpu").predict(image, boxes)
    again = loaded.predict(image, boxes)
    np.testing.assert_allclose(again.keypoints, direct.keypoints)
    np.testing.assert_allclose(again.confidence, direct.confidence, rtol=1e-6)
    del ckpt["keypoints_3d"]
    torch.save(ckpt, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="keypoints_3d"):
        KeypointPredictor.from_checkpoint(tmp_path / "bad.pt")


def test_decoding_override_and_checkpoints_without_the_field(tmp_path):
    """``decoding=`` overrides the checkpoint's; a checkpoint written before the field
    existed reads with the default (hard), as it was made."""
    model = _model(seed=4).eval()
    ckpt = model_checkpoint_entries(model, "gear", _Crop())
    del ckpt["model_config"]["decoding"]
    path = tmp_path / "old.pt"
    torch.save(ckpt, path)
    image = np.random.default_rng(2).integers(0, 255, (120, 160), dtype=np.uint8)
    boxes = np.array([[20.0, 30, 70, 90]])
    default = KeypointPredictor.from_checkpoint(path, device="cpu")
    soft = KeypointPredictor.from_checkpoint(path, device="cpu", decoding="expectation")
    assert default.model.config.decoding == "hard"
    assert soft.model.config.decoding == "expectation"
    a, b = default.predict(image, boxes), soft.predict(image, boxes)
    np.testing.assert_allclose(a.confidence, b.confidence, rtol=1e-6)
    assert not np.allclose(a.keypoints, b.keypoints)
    with pytest.raises(ValueError, match="decoding"):
        KeypointPredictor.from_checkpoint(path, device="cpu", decoding="soft")


def test_keypoints_node_decoding_reaches_the_predictor(tmp_path):
    from dkpmv.build import build_keypoint_source

    path = tmp_path / "net.pt"
    torch.save(model_checkpoint_entries(_model(seed=5).eval(), "gear", _Crop()), path)
    source, _ = build_keypoint_source({"name": "network", "decoding": "expectation"}, None,
                                      path, device="cpu")
    assert source.model.config.decoding == "expectation"
    source, _ = build_keypoint_source({"name": "network", "decoding": None}, None, path,
                                      device="cpu")
    assert source.model.config.decoding == "hard"


# ----------------------------------------------------------- test-time augmentation
def _dot_scene(h=240, w=320):
    """An image with one bright dot per box (the dot off the box centre)."""
    image = np.zeros((h, w), np.uint8)
    dots = np.array([[60, 70], [200, 120], [150, 190]])
    boxes = []
    for (u, v), side in zip(dots, [40, 60, 50]):
        image[v, u] = 255
        boxes.append([u - 0.2 * side - side / 2, v + 0.1 * side - side / 2,
                      u - 0.2 * side + side / 2, v + 0.1 * side + side / 2])
    return image, dots, np.array(boxes)


def test_tta_offsets_and_validation():
    from dkpmv.models import TestTimeAugmentation as TTA

    assert TTA().copies == 1 and TTA("cross").copies == 5 and TTA("grid").copies == 9
    off = TTA("grid", shift=0.04, scales=(0.9, 1.0, 1.1)).offsets()
    assert off.shape == (11, 3)
    np.testing.assert_array_equal(off[0], [0.0, 0.0, 1.0])  # row 0: the plain window
    assert set(np.round(off[:9, :2].ravel(), 6)) == {-0.04, 0.0, 0.04}
    np.testing.assert_array_equal(off[9:, 2], [0.9, 1.1])
    assert len({tuple(r) for r in off}) == 11
    for kwargs, field in [({"pattern": "ring"}, "tta.pattern"), ({"shift": 0.5}, "tta.shift"),
                          ({"shift": 0.0}, "tta.shift"), ({"scales": ()}, "tta.scales"),
                          ({"scales": (1.0, -1.0)}, "tta.scales")]:
        with pytest.raises(ValueError, match=field):
            TTA(**kwargs)
    with pytest.raises(ValueError, match="tta"):
        KeypointPredictor(_model(), 64, device="cpu", tta="grid")


@pytest.mark.parametrize("pattern", ["cross", "grid"])
def test_tta_fuses_the_crops_in_image_pixels(monkeypatch, pattern):
    from dkpmv.models import TestTimeAugmentation

    model = _model()
    monkeypatch.setattr(model, "forward", _fake_forward(model))
    tta = TestTimeAugmentation(pattern, shift=0.05, scales=(0.95, 1.0, 1.05))
    pred = KeypointPredictor(model, 64, enlarge=1.5, device="cpu", batch_size=7, tta=tta)
    image, dots, boxes = _dot_scene()
    out = pred.predict(image, boxes)
    n = model.num_keypoints
    assert out.keypoints.shape == (3, n, 2) and out.roi_prob.shape == (3, n)
    # Every crop finds the dot; the fused location is within one image pixel of it.
    assert np.abs(out.keypoints - dots[:, None, :]).max() <= 1.0
    # windows / keypoints_crop are those of the plain crops.
    for i, box in enumerate(boxes):
        win = crop_window_from_box(box, 64, 1.5)
        np.testing.assert_allclose(out.windows[i], win.as_array())
        np.testing.assert_allclose(win.crop_to_image(out.keypoints_crop[i]), out.keypoints[i],
                                   atol=1e-3)
    # The fake ROI probabilities are the same in every crop: their mean is unchanged.
    np.testing.assert_allclose(out.roi_prob[:, :2], [[0.9, 0.1]] * 3, atol=1e-3)
    assert out.visible[:, 0].all() and not out.visible[:, 1].any()


def test_tta_median_outvotes_a_wrong_crop(monkeypatch):
    """One crop of nine per detection is 20 crop px off: the median ignores it; the same
    prediction without augmentation is off by it."""
    from dkpmv.models import TestTimeAugmentation

    model = _model()
    base = _fake_forward(model)
    image, dots, boxes = _dot_scene()
    m = len(boxes)

    def forward(images, teacher_codes=None):
        out = base(images)
        kp = out.keypoints_crop.clone()
        kp[:m] += 20.0  # the first m crops of the batch: every detection's plain crop
        return dataclasses.replace(out, keypoints_crop=kp)

    monkeypatch.setattr(model, "forward", forward)
    plain = KeypointPredictor(model, 64, device="cpu").predict(image, boxes)
    assert np.abs(plain.keypoints - dots[:, None, :]).max() > 5.0
    tta = KeypointPredictor(model, 64, device="cpu", batch_size=64,
                            tta=TestTimeAugmentation("grid", shift=0.04))
    out = tta.predict(image, boxes)
    assert np.abs(out.keypoints - dots[:, None, :]).max() <= 1.0


def test_keypoints_node_tta_reaches_the_predictor(tmp_path):
    from dkpmv.build import build_keypoint_source

    path = tmp_path / "net.pt"
    torch.save(model_checkpoint_entries(_model(seed=6).eval(), "gear", _Crop()), path)
    node = {"name": "network", "tta": "grid", "tta_shift": 0.04, "tta_scales": [1.0, 1.1]}
    source, _ = build_keypoint_source(node, None, path, device="cpu")
    assert source.tta.pattern == "grid" and source.tta.shift == 0.04
    assert source.tta.copies == 10
    source, _ = build_keypoint_source({"name": "network"}, None, path, device="cpu")
    assert source.tta is None
    with pytest.raises(ValueError, match="tta.pattern"):
        build_keypoint_source({"name": "network", "tta": "many"}, None, path, device="cpu")
