"""scripts/show_keypoints.py and the error-coloured keypoint drawing (dkpmv/visualize.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from config_helpers import compose_config
from integration_helpers import OracleKeypoints, make_scene, write_robi_scene, write_tiny_checkpoint

import dkpmv.show_keypoints as sk
from dkpmv.data.image_ops import to_network_input
from dkpmv.models import KeypointPredictor
from dkpmv.objects import get_object
from dkpmv.paths import PathsConfig
from dkpmv.training.metrics import draw_keypoint_panels
from dkpmv.visualize import (
    ERROR_COLORS,
    LABEL_COLOR,
    UNSCORED_COLOR,
    decoded_cell_px,
    draw_keypoint_errors,
    error_colors,
)

ROOT = Path(__file__).resolve().parents[1]
sk.register_configs()


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A 3-instance, 4-view Gear scene (instance 1 at visibility 0.5) and tiny checkpoints."""
    root = tmp_path_factory.mktemp("robi")
    scene = make_scene(3, 4, np.random.default_rng(5), scene_number=2, low_visibility=(0,))
    write_robi_scene(root / "test", "Gear", scene)
    ckpts = {name: write_tiny_checkpoint(root / name / "best.pt", "gear", 16, seed=seed)
             for name, seed in (("a", 0), ("b", 1), ("perfect", 2))}
    return root, scene, ckpts


def _config(root: Path, out: Path, **kw):
    paths = PathsConfig(data_root=str(root), outputs_root=str(root / "outputs"), weights=None,
                        models_root=None)
    values = dict(object="gear", data_root=str(root / "test"), out=str(out), device="cpu",
                  num_crops=5, paths=paths)
    values.update(kw)
    return sk.ShowKeypointsConfig(**values)


def _png(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, path
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _count(img: np.ndarray, colour) -> int:
    return int(np.all(img == np.asarray(colour, np.uint8), axis=-1).sum())


class _Perfect:
    """A predictor that returns the exact labels (the oracle) with the real tiny network's
    crop geometry (windows, crop size, grid cell)."""

    def __init__(self, real: KeypointPredictor, oracle: OracleKeypoints):
        self.real, self.oracle = real, oracle
        self.object_name = "gear"

    keypoints_3d = property(lambda self: self.oracle.keypoints_3d)

    def predict(self, image, boxes):
        return self.oracle.predict(image, boxes)

    def __getattr__(self, name):
        return getattr(self.real, name)


@pytest.fixture
def perfect(data):
    """A loader for :func:`show_keypoints`: ``checkpoints=[.../perfect]`` gives
    :class:`_Perfect`, others load normally."""
    _, scene, _ = data
    gear = get_object("gear")
    oracle = OracleKeypoints(gear.keypoints(16), gear.mesh.vertices,
                             {scene.scene_number: scene}, noise_px=0.0)

    def load(obj, checkpoint, index, device):
        real, path = sk.load_predictor(obj, checkpoint, index, device)
        return (_Perfect(real, oracle) if path.parent.name == "perfect" else real), path

    return load


# ----------------------------------------------------------------------------- drawing


def test_error_colors_follow_the_documented_scale():
    c = error_colors(np.array([0.0, 1.0, 1.5, 2.0, 3.9, 4.0, 9.0, np.nan]))
    green, yellow, orange, red = (tuple(x) for x in ERROR_COLORS)
    assert [tuple(int(v) for v in x) for x in c] == [
        green, green, yellow, yellow, orange, red, red, UNSCORED_COLOR]


def test_draw_keypoint_errors_colours_and_size():
    rng = np.random.default_rng(0)
    crop = np.full((64, 64), 100, np.uint8)
    labels = rng.uniform(8, 56, (10, 2))
    ones = np.ones(10, bool)
    exact = draw_keypoint_errors(crop, labels, labels, ones, ones, cell_px=4.0, upscale=3)
    assert exact.shape == (192, 192, 3) and exact.dtype == np.uint8
    assert _count(exact, ERROR_COLORS[0]) > 0 and _count(exact, LABEL_COLOR) > 0
    assert all(_count(exact, c) == 0 for c in ERROR_COLORS[1:])
    far = draw_keypoint_errors(crop, labels, labels + [20.0, 0.0], ones, ones, 4.0, 3)
    assert _count(far, ERROR_COLORS[3]) > 0 and _count(far, ERROR_COLORS[0]) == 0
    # predictions without a label are grey, never scored
    lone = draw_keypoint_errors(crop, labels, labels + 20.0, ~ones, ones, 4.0, 3, caption="")
    assert _count(lone, UNSCORED_COLOR) > 0 and all(_count(lone, c) == 0 for c in ERROR_COLORS)


def test_decoded_cell_px_reads_the_grid_off_the_predictions():
    idx = np.random.default_rng(1).integers(0, 16, (5, 8, 2))
    assert decoded_cell_px((idx + 0.5) * 4.0 - 0.5, 64) == 4.0
    assert decoded_cell_px((idx + 0.5) * 2.0 - 0.5, 64) == 2.0
    assert decoded_cell_px(np.array([[1.234, 5.0]]), 64) is None


def test_training_panels_use_the_same_drawing():
    rng = np.random.default_rng(2)
    S, P, N = 64, 2, 12
    crops = rng.integers(0, 255, (P, S, S), dtype=np.uint8)
    true = rng.uniform(0, S - 1, (P, N, 2))
    pred = (rng.integers(0, 16, (P, N, 2)) + 0.5) * 4.0 - 0.5  # 2^4 grid, 4 px cells
    roi_t, roi_p = rng.random((P, N)) > 0.2, rng.random((P, N)) > 0.2
    panels = draw_keypoint_panels(to_network_input(crops), true, pred, roi_t, roi_p, upscale=2)
    assert panels.shape == (P, 2 * S, 2 * S, 3) and panels.dtype == np.uint8
    for p in range(P):
        expected = draw_keypoint_errors(crops[p], true[p], pred[p], roi_t[p], roi_p[p], 4.0, 2)
        assert np.array_equal(panels[p], expected)


# ----------------------------------------------------------------------------- the script


def test_grid_of_two_checkpoints(data, tmp_path):
    root, _, ckpts = data
    out = tmp_path / "grid" / "keypoints.png"
    cfg = _config(root, out, checkpoints=[str(ckpts["a"].parent), str(ckpts["b"])],
                  labels=["seed 0", "seed 1"])
    res = sk.show_keypoints(cfg)
    assert res.path == out and out.is_file()
    assert not list(out.parent.glob(".*.tmp"))  # written atomically, nothing left behind
    img = _png(out)
    assert img.shape == res.image_shape
    R, C, panel = 5, 2, 64 * 4  # tiny crops (64 px) at the zoom reaching panel_px = 256
    assert len(res.crops) == R and len(res.checkpoints) == C
    assert res.panel_origins.shape == (R, C, 2)
    assert np.all(np.diff(res.panel_origins[:, :, 0], axis=0) >= panel)
    assert np.all(np.diff(res.panel_origins[:, :, 1], axis=1) >= panel)
    y, x = res.panel_origins[-1, -1]
    assert y + panel <= img.shape[0] and x + panel <= img.shape[1]
    # the same crops for every checkpoint, visible instances preferred
    assert all(c.visibility >= 0.75 for c in res.crops)
    for col in res.checkpoints:
        assert col.errors_px.shape == (R, 16) and col.element.shape == (R,)
        e = col.errors_px
        assert np.all(np.isnan(e) | (np.isfinite(e) & (e >= 0)))
        assert len(col.panels) == R and all(p.shape == (panel, panel, 3) for p in col.panels)
    s = res.checkpoints[1].summary()
    assert s["count"] > 0 and np.isfinite([s["median_px"], s["p90_px"], s["median_cells"]]).all()
    table = res.table()
    assert "seed 0" in table and "seed 1" in table and "median px" in table
    # deterministic: the same seed picks the same crops
    again = sk.show_keypoints(cfg)
    assert [(c.scene, c.view, c.instance_id) for c in again.crops] == [
        (c.scene, c.view, c.instance_id) for c in res.crops]


def test_perfect_predictor_has_zero_error_and_is_green(data, tmp_path, perfect):
    root, _, ckpts = data
    cfg = _config(root, tmp_path / "kp.png", checkpoints=[str(ckpts["perfect"].parent),
                                                          str(ckpts["a"].parent)])
    res = sk.show_keypoints(cfg, load=perfect)
    col = res.checkpoints[0]
    assert col.label == "perfect"
    assert np.all(np.isfinite(col.errors_px)) and np.allclose(col.errors_px, 0.0, atol=1e-6)
    assert col.summary()["median_cells"] == pytest.approx(0.0, abs=1e-6)
    img = _png(res.path)
    panel = col.panels[0].shape[0]
    for y, x in res.panel_origins[:, 0]:
        cell = img[y:y + panel, x:x + panel]
        assert _count(cell, ERROR_COLORS[0]) > 0
        assert all(_count(cell, c) == 0 for c in ERROR_COLORS[1:])


def test_low_visibility_crops_only_fill_up():
    vis = np.array([0.9, 0.5, np.nan, 0.8, 0.76, 0.1])
    pick = sk.choose_crops(vis, 3, 0.75, np.random.default_rng(0))
    assert sorted(pick.tolist()) == [0, 3, 4]
    pick = sk.choose_crops(vis, 5, 0.75, np.random.default_rng(0))
    assert {0, 3, 4} <= set(pick.tolist()) and len(pick) == 5
    assert sk.choose_crops(vis, 10, 0.75, np.random.default_rng(0)).tolist() == list(range(6))


def test_bad_arguments_name_the_field(data, tmp_path):
    root, _, ckpts = data
    a = str(ckpts["a"].parent)
    with pytest.raises(ValueError, match="labels: expected 2 entries"):
        sk.show_keypoints(_config(root, tmp_path / "x.png", checkpoints=[a, a], labels=["one"]))
    with pytest.raises(ValueError, match="checkpoints: expected at least one"):
        sk.show_keypoints(_config(root, tmp_path / "x.png", checkpoints=[]))
    with pytest.raises(ValueError, match="object: unknown object 'teapot'"):
        sk.show_keypoints(_config(root, tmp_path / "x.png", object="teapot", checkpoints=[a]))
    with pytest.raises(ValueError, match="num_crops"):
        sk.show_keypoints(_config(root, tmp_path / "x.png", checkpoints=[a], num_crops=0))
    with pytest.raises(ValueError, match="data_root: no ensenso test scenes of gear"):
        sk.show_keypoints(_config(tmp_path / "empty", tmp_path / "x.png", checkpoints=[a]))
    with pytest.raises(ValueError, match=r"checkpoints\[0\].*trained for object 'gear'"):
        sk.show_keypoints(_config(root, tmp_path / "x.png", object="zigzag", checkpoints=[a]))
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        sk.show_keypoints(_config(root, tmp_path / "x.png", checkpoints=[str(tmp_path / "no")]))
    assert not (tmp_path / "x.png").exists()


def test_config_composes_into_the_schema():
    node = compose_config("show_keypoints", [
        "object=tube_fitting", "checkpoints=[pretrained,outputs/train/tube_fitting/r1]",
        "labels=[shipped,r1]", "num_crops=4"])
    cfg = sk.config_from_node(node)
    assert cfg.object["name"] == "tube_fitting" and cfg.sensor["name"] == "ensenso"
    assert cfg.checkpoints == ["pretrained", "outputs/train/tube_fitting/r1"]
    assert sk.column_labels(cfg) == ["shipped", "r1"] and cfg.num_crops == 4
    assert cfg.out == "outputs/show_keypoints/tube_fitting/keypoints.png"
    assert sk.column_labels(sk.ShowKeypointsConfig(
        checkpoints=["pretrained", "outputs/train/gear/run7", "x/run8/last.pt"])) == [
        "pretrained", "run7", "run8/last.pt"]


def test_command_line(data, tmp_path):
    """``python scripts/show_keypoints.py ...`` as a user runs it."""
    root, _, ckpts = data
    out = tmp_path / "cli.png"
    proc = subprocess.run(
        [sys.executable, "scripts/show_keypoints.py", "object=gear",
         f"checkpoints=[{ckpts['a'].parent},{ckpts['b'].parent}]", "labels=[A,B]",
         "num_crops=2", f"data_root={root / 'test'}", f"out={out}", "device=cpu",
         f"hydra.run.dir={tmp_path / 'hydra'}"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert str(out) in proc.stdout and "median px" in proc.stdout
    assert _png(out).shape[1] >= 2 * 256
