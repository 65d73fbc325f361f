"""dkpmv.infer (scripts/infer.py): poses JSON, BOP CSV, overlays and tracks of one scene."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from config_helpers import compose_config
from integration_helpers import (
    OracleKeypoints,
    make_scene,
    pose_error_transform,
    write_robi_scene,
    write_tiny_checkpoint,
)

from dkpmv.geometry.transforms import invert_transform
from dkpmv.infer import bop_rows, infer_scene, register_configs
from dkpmv.objects import get_object
from dkpmv.visualize import COLORS

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
BOP_HEADER = "scene_id,im_id,obj_id,score,R,t,time"


@pytest.fixture(scope="module")
def scene_fixture(tmp_path_factory):
    root = tmp_path_factory.mktemp("robi")
    scene = make_scene(3, 5, np.random.default_rng(21), scene_number=4)
    scene_dir = write_robi_scene(root, "Gear", scene)
    ckpt = write_tiny_checkpoint(root / "run" / "best.pt", "gear", 16)
    return scene_dir, scene, ckpt


def compose_infer(overrides):
    return compose_config("infer", overrides, register=register_configs)


def _oracle(scene, **kw):
    gear = get_object("gear")
    return OracleKeypoints(gear.keypoints(32), gear.mesh.vertices, {scene.scene_number: scene},
                           **kw)


def _parse_bop(path: Path) -> list[dict]:
    lines = path.read_text().splitlines()
    assert lines[0] == BOP_HEADER
    rows = []
    for line in lines[1:]:
        f = line.split(",")
        assert len(f) == 7, line
        R = np.array([float(x) for x in f[4].split()])
        t = np.array([float(x) for x in f[5].split()])
        assert R.shape == (9,) and t.shape == (3,)
        rows.append({"scene_id": int(f[0]), "im_id": int(f[1]), "obj_id": int(f[2]),
                     "score": float(f[3]), "R": R.reshape(3, 3), "t": t, "time": float(f[6])})
    return rows


def _colour_pixels(img_rgb: np.ndarray, colour) -> int:
    return int(np.all(np.abs(img_rgb.astype(int) - np.array(colour)) <= 10, axis=-1).sum())


def test_infer_writes_every_file(scene_fixture, tmp_path):
    scene_dir, scene, ckpt = scene_fixture
    out = tmp_path / "out"
    res = infer_scene(compose_infer([f"scene={scene_dir}", f"checkpoint={ckpt.parent}",
                                     "views=4"]), out, keypoint_source=_oracle(scene, noise_px=0.2))
    assert res.status == ["correct"] * 3
    poses = json.loads((out / "poses.json").read_text())
    assert poses["object"] == "gear" and poses["obj_id"] == 4 and len(poses["views"]) == 4
    assert len(poses["objects"]) == 3
    for o in poses["objects"]:
        T = np.array(o["T_world_obj"])
        assert T.shape == (4, 4) and o["status"] == "correct" and 0 < o["score"] <= 1
        assert set(o["support"]) <= set(poses["views"])

    rows = _parse_bop(out / "poses_bop.csv")
    assert len(rows) == 3 * 4  # one row per object and view
    stems = poses["views"]
    T_cw = {s: invert_transform(np.array(json.loads(
        (scene_dir / "Ensenso" / "Stereo" / f"LEFT_{s}.json").read_text().splitlines()[0]
    )["cam_pose"]).reshape(4, 4)) for s in stems}
    for r in rows:
        assert r["scene_id"] == 4 and r["obj_id"] == 4
        assert f"view_{r['im_id']}" in stems  # im_id is the view's id, not its subset index
        np.testing.assert_allclose(r["R"] @ r["R"].T, np.eye(3), atol=1e-6)
        # rows are camera-frame poses: back in the world they are one of the estimates
        T_co = np.eye(4)
        T_co[:3, :3], T_co[:3, 3] = r["R"], r["t"]
        T_wo = invert_transform(T_cw[f"view_{r['im_id']}"]) @ T_co
        d = [np.abs(T_wo - np.array(o["T_world_obj"])).max() for o in poses["objects"]]
        assert min(d) < 1e-3

    for s in stems:
        img = cv2.imread(str(out / f"overlay_{s}.png"))[..., ::-1]
        assert img.shape == (scene.image_size[1], scene.image_size[0], 3)
        assert _colour_pixels(img, COLORS["correct"]) > 50
        assert _colour_pixels(img, COLORS["wrong"]) == 0
    tracks = cv2.imread(str(out / "tracks.png"))
    assert tracks is not None and tracks.ndim == 3
    assert {p.name for p in res.files} >= {"poses.json", "poses_bop.csv", "tracks.png"}


def test_wrong_poses_are_drawn_red(scene_fixture, tmp_path):
    scene_dir, scene, ckpt = scene_fixture
    wrong = _oracle(scene, noise_px=0.2, pose_error=pose_error_transform(25.0, 20.0))
    out = tmp_path / "out"
    res = infer_scene(compose_infer([f"scene={scene_dir}", f"checkpoint={ckpt}"]), out,
                      keypoint_source=wrong)
    assert res.status == ["wrong"] * 3
    img = cv2.imread(str(out / "overlay_view_0.png"))[..., ::-1]
    assert _colour_pixels(img, COLORS["wrong"]) > 50
    assert _colour_pixels(img, COLORS["correct"]) == 0


def test_tiny_checkpoint_end_to_end(scene_fixture, tmp_path):
    """The real predictor (random weights) through infer: files exist and parse."""
    scene_dir, _, ckpt = scene_fixture
    out = tmp_path / "out"
    res = infer_scene(compose_infer([f"scene={scene_dir}", f"checkpoint={ckpt}",
                                     "solver=pnp_fusion", "device=cpu"]), out)
    assert len(_parse_bop(out / "poses_bop.csv")) == 5 * len(res.estimate.objects)
    assert len(list(out.glob("overlay_view_*.png"))) == 5
    assert (out / "tracks.png").is_file() and (out / "poses.json").is_file()


def test_oracle_keypoints_need_no_checkpoint(scene_fixture, tmp_path):
    """keypoints=oracle: the object comes from the scene's folder (or object=), every
    instance is found; the keypoint source is recorded."""
    scene_dir, _, _ = scene_fixture
    res = infer_scene(compose_infer([f"scene={scene_dir}", "keypoints=oracle",
                                     "keypoints.sigma_px=0.2"]), tmp_path / "a")
    assert res.status == ["correct"] * 3
    poses = json.loads((tmp_path / "a" / "poses.json").read_text())
    assert poses["object"] == "gear" and poses["checkpoint"] is None
    assert poses["keypoints"] == "oracle σ0.2px"
    res = infer_scene(compose_infer([f"scene={scene_dir}", "keypoints=oracle", "object=gear",
                                     "views=3"]), tmp_path / "b")
    assert len(res.estimate.objects) == 3
    with pytest.raises(ValueError, match="object=<name>"):
        infer_scene(compose_infer([f"scene={tmp_path / 'Scene_1'}", "keypoints=oracle"]),
                    tmp_path / "c")
    with pytest.raises(Exception, match="sigma"):
        compose_infer([f"scene={scene_dir}", "keypoints=oracle", "keypoints.sigma=3"])


def test_bad_arguments(scene_fixture, tmp_path):
    scene_dir, _, ckpt = scene_fixture
    with pytest.raises(ValueError, match="scene"):
        infer_scene(compose_infer([f"checkpoint={ckpt}"]), tmp_path)
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        infer_scene(compose_infer([f"scene={scene_dir}", f"checkpoint={tmp_path}/no.pt"]),
                    tmp_path)


def test_bop_rows_are_camera_frame_poses():
    rng = np.random.default_rng(0)
    T_cw = np.stack([np.eye(4), np.eye(4)])
    T_cw[1, :3, 3] = [10.0, -5.0, 2.0]
    T_wo = np.eye(4)[None].repeat(2, 0)
    T_wo[:, :3, 3] = rng.normal(size=(2, 3)) * 100
    rows = bop_rows(7, 4, T_cw, T_wo, np.array([0.9, 0.5]), 1.25, im_ids=[3, 8])
    assert len(rows) == 4
    f = rows[1].split(",")
    assert f[:4] == ["7", "8", "4", "0.900000"] and f[6] == "1.2500"
    np.testing.assert_allclose([float(x) for x in f[5].split()], T_wo[0, :3, 3] + [10, -5, 2],
                               atol=1e-5)
    with pytest.raises(ValueError, match="im_ids"):
        bop_rows(7, 4, T_cw, T_wo, np.array([0.9, 0.5]), 1.0, im_ids=[1])


@pytest.mark.slow
def test_infer_script(scene_fixture, tmp_path):
    """``scripts/infer.py scene=... checkpoint=... solver=...`` as a user runs it."""
    import subprocess
    import sys

    scene_dir, _, ckpt = scene_fixture
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "scripts/infer.py", f"scene={scene_dir}", f"checkpoint={ckpt.parent}",
         "views=4", "solver=pnp_fusion_refine", f"hydra.run.dir={out}"],
        cwd=CONFIGS.parent, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "objects estimated" in proc.stdout
    poses = json.loads((out / "poses.json").read_text())
    assert poses["solver"]["_target_"] == "dkpmv.pose.PnPFusionSolver"
    assert poses["solver"]["config"]["refine"] is True
    assert len(list(out.glob("overlay_view_*.png"))) == 4
    _parse_bop(out / "poses_bop.csv")
