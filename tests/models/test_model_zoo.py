"""The shipped weights (dkpmv/models/zoo.py): slim half-precision files, the manifest,
verification, ``KeypointPredictor.from_pretrained`` and ``checkpoint=pretrained``."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from integration_helpers import tiny_model_config

from dkpmv.build import find_checkpoint, is_pretrained_path
from dkpmv.models import KeypointNetSAT, KeypointPredictor, load_checkpoint
from dkpmv.models.checkpoint import model_checkpoint_entries
from dkpmv.models.zoo import (
    MANIFEST_NAME,
    PretrainedEntry,
    available_pretrained,
    pretrained_checkpoint,
    read_manifest,
    sha256_of,
    slim_checkpoint,
    update_manifest,
    weights_dir,
)
from dkpmv.objects import get_object

SHIPPED = ("gear", "zigzag", "tube_fitting", "chrome_screw", "eye_bolt", "din_connector",
           "dsub_connector")


def _entry(name: str, path, **kw) -> PretrainedEntry:
    values = dict(object=name, file=path.name, sha256=sha256_of(path),
                  size_bytes=path.stat().st_size, dtype="float16", model="custom", sat=True,
                  gnn="attention", num_keypoints=16, crop_size=64, command="python x",
                  render_command="python y", commit="abc", machine="test", train_minutes=0.0,
                  steps=0)
    values.update(kw)
    return PretrainedEntry(**values)


@pytest.fixture
def zoo(tmp_path, monkeypatch):
    """A one-object zoo (random-init tiny Gear model, float16) in DKPMV_WEIGHTS."""
    torch.manual_seed(0)
    obj = get_object("gear")
    model = KeypointNetSAT(tiny_model_config(16), obj.keypoints(16)).eval()
    ckpt = model_checkpoint_entries(model, "gear", {"enlarge": 1.5, "sat": True})
    path = tmp_path / "gear.pt"
    torch.save(slim_checkpoint(ckpt, half=True), path)
    update_manifest(_entry("gear", path), tmp_path)
    monkeypatch.setenv("DKPMV_WEIGHTS", str(tmp_path))
    return tmp_path, model


def test_slim_checkpoint_halves_float_weights_only():
    obj = get_object("gear")
    model = KeypointNetSAT(tiny_model_config(16), obj.keypoints(16))
    ckpt = {**model_checkpoint_entries(model, "gear", {"enlarge": 1.5}), "optimizer": {}}
    slim = slim_checkpoint(ckpt, half=True, zoo={"run": "r"})
    assert "optimizer" not in slim and slim["zoo"] == {"run": "r"}
    params = {n for n, _ in model.named_parameters()}
    for k, v in slim["model"].items():
        src = ckpt["model"][k]
        assert v.dtype == (torch.float16 if k in params else src.dtype), k
    assert torch.equal(slim["model"]["keypoints_3d"], ckpt["model"]["keypoints_3d"])
    with pytest.raises(ValueError, match="missing keys"):
        slim_checkpoint({"model": {}})


def test_from_pretrained_loads_the_verified_half_weights(zoo):
    root, model = zoo
    assert weights_dir() == root and available_pretrained() == ["gear"]
    pred = KeypointPredictor.from_pretrained("gear")
    assert pred.object_name == "gear"
    x = torch.rand(2, 3, 64, 64)
    with torch.inference_mode():
        ref = model(x).keypoints_crop
        got = pred.model(x).keypoints_crop
    # float16 weights: the decoded cells agree for nearly every keypoint
    assert (ref - got).abs().max(dim=-1).values.le(1e-3).float().mean() > 0.9
    assert np.allclose(pred.keypoints_3d, model.keypoints_3d.double().numpy())


def test_pretrained_errors_name_the_object_and_file(zoo):
    root, _ = zoo
    with pytest.raises(FileNotFoundError, match="'zigzag'.*manifest.json.*shipped: gear"):
        pretrained_checkpoint("zigzag")
    data = bytearray((root / "gear.pt").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (root / "gear.pt").write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"gear\.pt: SHA-256 .* does not match"):
        KeypointPredictor.from_pretrained("gear")
    (root / "gear.pt").unlink()
    with pytest.raises(FileNotFoundError, match=r"missing file .*gear\.pt"):
        pretrained_checkpoint("gear")


def test_manifest_rejects_unknown_and_missing_fields(tmp_path):
    (tmp_path / "manifest.json").write_text('{"weights": {"gear": {"object": "gear", "x": 1}}}')
    with pytest.raises(ValueError, match=r"weights\.gear: unknown fields \['x'\].*missing"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match="manifest.json: not valid JSON"):
        read_manifest(tmp_path)
    assert read_manifest(tmp_path / "nowhere") == {}


def test_update_manifest_replaces_one_entry(zoo):
    root, _ = zoo
    entry = read_manifest(root)["gear"]
    update_manifest(dataclasses.replace(entry, steps=7), root)
    assert read_manifest(root)["gear"].steps == 7 and list(read_manifest(root)) == ["gear"]
    # the manifest's other sections (the detectors') are kept as they are
    manifest = root / "manifest.json"
    data = json.loads(manifest.read_text())
    data["detectors"] = {"gear": {"file": "detector_gear.pt", "steps": 3}}
    manifest.write_text(json.dumps(data))
    update_manifest(dataclasses.replace(entry, steps=8), root)
    assert json.loads(manifest.read_text())["detectors"] == {
        "gear": {"file": "detector_gear.pt", "steps": 3}}
    assert read_manifest(root)["gear"].steps == 8


def test_find_checkpoint_pretrained_and_fallback(zoo, tmp_path):
    root, _ = zoo
    assert find_checkpoint("gear", "pretrained", None) == root / "gear.pt"
    runs = tmp_path / "runs"
    # no trained run: the shipped weights only when asked to fall back
    assert find_checkpoint("gear", None, str(runs)) is None
    shipped = find_checkpoint("gear", None, str(runs), pretrained_fallback=True)
    assert shipped == root / "gear.pt" and is_pretrained_path(shipped)
    # a trained run wins over the shipped weights
    trained = runs / "gear" / "run1" / "best.pt"
    trained.parent.mkdir(parents=True)
    trained.write_bytes(b"x")
    assert find_checkpoint("gear", None, str(runs), pretrained_fallback=True) == trained
    assert not is_pretrained_path(trained)
    assert find_checkpoint("zigzag", None, str(runs), pretrained_fallback=True) is None


def assert_valid_keypoint_set(obj, keypoints: np.ndarray) -> None:
    """``keypoints`` (N, 3) mm lie on the surface of ``obj`` and, for a discretely symmetric
    object, are whole orbits of its group (but for the ``N mod |G|`` plain picks).

    Not "equal to ``obj.keypoints(N)``": a network's keypoints are the ones it was trained
    with (they travel in its checkpoint), and the FPS of the code that runs now may differ.
    """
    from scipy.spatial import cKDTree

    from dkpmv.objects.checks import point_surface_distance
    from dkpmv.objects.keypoints import keypoint_symmetries

    off_surface = point_surface_distance(keypoints, obj.mesh.vertices, obj.mesh.faces).max()
    assert off_surface < 1e-4, f"{obj.name}: a keypoint is {off_surface:.2g} mm off the surface"
    G = keypoint_symmetries(obj)
    if G is None:
        return
    tree = cKDTree(keypoints)
    images = keypoints @ G[:, :3, :3].transpose(0, 2, 1) + G[:, None, :3, 3]  # (M, N, 3)
    matched = (tree.query(images.reshape(-1, 3))[0] < 1e-3).reshape(len(G), -1).sum(axis=1)
    assert matched.min() >= len(keypoints) - len(keypoints) % len(G), (obj.name, matched)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_weights_verify_load_and_match_the_manifest(name, monkeypatch):
    """The repository's own weights/: every shipped object loads and is what it claims."""
    monkeypatch.delenv("DKPMV_WEIGHTS", raising=False)
    entry = read_manifest()[name]
    path = pretrained_checkpoint(name)
    ckpt = load_checkpoint(path)
    assert ckpt["object"] == name and ckpt["model_config"]["num_keypoints"] == entry.num_keypoints
    assert bool(ckpt["crop_config"].get("sat")) == entry.sat
    assert path.stat().st_size < 10 * 2**20
    assert_valid_keypoint_set(get_object(name), np.asarray(ckpt["keypoints_3d"]))
    pred = KeypointPredictor.from_pretrained(name)
    out = pred.predict_crops(np.zeros((1, entry.crop_size, entry.crop_size, 3), np.uint8))
    assert out.keypoints.shape == (1, entry.num_keypoints, 2)
    # each file carries its confidence calibration (fitted on its validation crops)
    cal = pred.calibration
    assert cal is not None and cal.num_keypoints > 10_000
    assert cal.sigma_px[0] > 2 * cal.sigma_px[-1]  # confidence separates good from bad
    assert out.weights.shape == out.confidence.shape and np.all(out.weights <= 1 + 1e-12)


def test_ladder_falls_back_to_shipped_weights_of_the_same_architecture(zoo, tmp_path):
    from dkpmv.eval.ladder import find_model_checkpoint

    root, _ = zoo
    update_manifest(dataclasses.replace(read_manifest(root)["gear"], model="tiny"), root)
    assert find_model_checkpoint("gear", "tiny", tmp_path / "none") == root / "gear.pt"
    assert find_model_checkpoint("gear", "full", tmp_path / "none") is None
    assert find_model_checkpoint("zigzag", "tiny", tmp_path / "none") is None


@pytest.mark.parametrize("name", ("gear", "tube_fitting", "eye_bolt", "chrome_screw",
                                  "din_connector"))
def test_shipped_detector_matches_its_provenance_and_detects(name, monkeypatch):
    """weights/detector_<object>.pt (detector=learned weights=pretrained) is the file its
    JSON describes and runs on a view."""
    from dkpmv.detection.base import DetectionContext
    from dkpmv.detection.learned import LearnedDetector, LearnedDetectorConfig
    from dkpmv.objects import OBJECT_NAMES

    monkeypatch.delenv("DKPMV_WEIGHTS", raising=False)
    prov = json.loads((weights_dir() / MANIFEST_NAME).read_text())["detectors"][name]
    assert prov["object"] == name
    assert sha256_of(weights_dir() / prov["file"]) == prov["sha256"]
    assert prov["val"]["ap50"] > 0.8  # the bar for shipping a detector (Zigzag missed it)
    det = LearnedDetector(LearnedDetectorConfig(weights="pretrained", device="cpu"))
    class_id = list(OBJECT_NAMES).index(name)
    views = det.detect([np.full((512, 640, 3), 128, np.uint8)],
                       DetectionContext(class_id=class_id))
    assert len(views) == 1 and all(d.class_id == class_id for d in views[0])
