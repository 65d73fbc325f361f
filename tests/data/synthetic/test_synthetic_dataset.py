"""Dataset rendering: resumable runs, reproducible scenes, and the Hydra entry point."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from dkpmv.data.robi import list_robi_scenes, list_synthetic_frames, read_robi_scene
from dkpmv.data.sensors import get_sensor
from dkpmv.data.synthetic.config import EngineConfig, RenderConfig, SceneConfig
from dkpmv.data.synthetic.engine import DatasetConfig, render_dataset
from dkpmv.geometry.camera import project_world_points

REPO = Path(__file__).resolve().parents[3]


def tiny(root: Path, split: str, num_scenes: int, views: int = 2, **kw) -> DatasetConfig:
    engine = EngineConfig(
        sensor="ensenso", views=views,
        scene=SceneConfig(min_instances=3, max_instances=4, decomposition="hull",
                          max_steps_per_batch=300),
        render=RenderConfig(scale=0.1))
    return DatasetConfig(object="gear", split=split, num_scenes=num_scenes, base_seed=11,
                         output_root=str(root), workers=1, engine=engine, **kw)


def _snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def assert_same_files(a: dict[str, bytes], b: dict[str, bytes]) -> None:
    """Same files; JSON, masks and depth byte-identical. Shaded images may differ by a grey
    level in a few pixels: llvmpipe's shading is not bit-reproducible across processes in
    every case (rare; geometry, masks and poses are)."""
    import cv2

    assert sorted(a) == sorted(b)
    for k in a:
        if a[k] == b[k]:
            continue
        assert k.endswith(("_Left.png", ".bmp")), k
        x = cv2.imdecode(np.frombuffer(a[k], np.uint8), cv2.IMREAD_UNCHANGED).astype(int)
        y = cv2.imdecode(np.frombuffer(b[k], np.uint8), cv2.IMREAD_UNCHANGED).astype(int)
        assert x.shape == y.shape and np.abs(x - y).max() <= 2, k
        assert (x != y).mean() < 0.01, k


def test_train_split_resumes_and_reproduces(tmp_path):
    s1 = render_dataset(tiny(tmp_path, "train", 2), progress=False)
    assert s1.generated == [0, 1] and s1.skipped == [] and s1.views == 4
    obj_dir = s1.output_dir
    assert obj_dir.name == "Gear_synthetic"
    assert list_synthetic_frames(obj_dir) == ["000000_0", "000000_1", "000001_0", "000001_1"]
    first = _snapshot(obj_dir)
    assert (tmp_path / "models" / "Gear.stl").is_file()
    info = json.loads((tmp_path / "models" / "models_info.json").read_text())
    assert "4" in info and info["4"]["diameter"] > 0

    # A killed run: scene 1 lost its last JSON (JSON is written last, so it is incomplete).
    (obj_dir / "000001_1.json").unlink()
    s2 = render_dataset(tiny(tmp_path, "train", 4), progress=False)
    assert s2.generated == [1, 2, 3] and s2.skipped == [0]
    after = _snapshot(obj_dir)
    # Untouched and regenerated files are byte-identical: scenes are functions of their seed.
    assert_same_files({k: after[k] for k in first}, first)
    assert len(list_synthetic_frames(obj_dir)) == 8

    s3 = render_dataset(tiny(tmp_path, "train", 4), progress=False)
    assert s3.generated == [] and s3.skipped == [0, 1, 2, 3]


def test_test_split_resumes_and_ignores_half_written_scenes(tmp_path):
    s1 = render_dataset(tiny(tmp_path, "test", 2, views=3), progress=False)
    assert s1.generated == [0, 1]
    obj_dir = tmp_path / "Gear"
    scene2 = obj_dir / "Scene_2"
    before = _snapshot(scene2)
    # Half-written states: scene 2 lost its list.txt; a leftover temporary of scene 3.
    (scene2 / "Ensenso" / "list.txt").unlink()
    leftover = obj_dir / ".Scene_3.Ensenso.tmp" / "Ensenso"
    leftover.mkdir(parents=True)
    (leftover / "list.txt").write_text("view_0\n")
    assert [p.name for p in list_robi_scenes(tmp_path, "gear", "ensenso")] == ["Scene_1"]

    s2 = render_dataset(tiny(tmp_path, "test", 4, views=3), progress=False)
    assert s2.generated == [1, 2, 3] and s2.skipped == [0]
    assert_same_files(_snapshot(scene2), before)
    scenes = list_robi_scenes(tmp_path, "gear", "ensenso")
    assert [p.name for p in scenes] == ["Scene_1", "Scene_2", "Scene_3", "Scene_4"]
    assert not any(p.name.startswith(".") for p in obj_dir.iterdir())
    inside = []
    for sd in scenes:
        scene = read_robi_scene(sd, "ensenso")
        assert len(scene.views) == 3 and 1 <= len(scene.instances) <= 4
        # DESIGN.md §7: GT objects must project inside the image in most views.
        centres = np.stack([i.T_world_obj[:3, 3] for i in scene.instances])
        for v in scene.views:
            H, W = v.load_image().shape[:2]
            uv, z = project_world_points(centres, v.K[None], v.T_cam_world[None])
            inside.append((z[0] > 0) & (uv[0, :, 0] >= -0.5) & (uv[0, :, 0] <= W - 0.5)
                          & (uv[0, :, 1] >= -0.5) & (uv[0, :, 1] <= H - 0.5))
        for v in scene.views:
            assert set(v.visibility) == {i.instance_id for i in scene.instances}
            vis = np.array(list(v.visibility.values()))
            assert np.all((vis >= 0) & (vis <= 1))
            m = v.load_mask()
            assert set(np.unique(m)) <= {0} | set(v.visibility)
            for iid, f in v.visibility.items():
                assert (f > 0) == bool((m == iid).any())
    assert np.concatenate(inside).mean() > 0.9


def test_hydra_config_composes_to_dataset_config():
    from config_helpers import compose_config
    from hydra.errors import ConfigCompositionException

    from dkpmv.data.synthetic import render_synthetic as mod
    from dkpmv.data.synthetic.config import SPLIT_BASE_SEED

    cfg = compose_config("render_synthetic", ["object=zigzag", "split=test", "num_scenes=9",
                                              "sensor=realsense"], register=mod.register_configs)
    dc = mod.dataset_config(cfg)
    assert (dc.object, dc.split, dc.num_scenes, dc.engine.views) == ("zigzag", "test", 9, 8)
    assert dc.engine.sensor == get_sensor("realsense")
    assert dc.base_seed == SPLIT_BASE_SEED["test"] == 100000
    assert isinstance(dc.engine.scene, SceneConfig) and dc.engine.render.scale == 0.5
    train = mod.dataset_config(compose_config("render_synthetic", ["views=2"]))
    assert (train.object, train.split, train.engine.views, train.base_seed) == (
        "gear", "train", 2, 0)
    with pytest.raises(ConfigCompositionException):
        compose_config("render_synthetic", ["scene.max_instancez=3"])


def test_sensor_override_reaches_the_rendered_cam_K(tmp_path):
    """``sensor.cx=...`` on render_synthetic reaches the EngineConfig (the spec, not the
    name) and the ``cam_K`` written with a rendered test scene (scaled with the images)."""
    from dataclasses import replace

    from config_helpers import compose_config

    from dkpmv.data.synthetic import render_synthetic as mod

    dc = mod.dataset_config(compose_config("render_synthetic", [
        "split=test", "num_scenes=1", "views=1", "sensor.cx=400.5", "sensor.fy=1000"],
        register=mod.register_configs))
    spec = dc.engine.sensor
    assert (spec.name, spec.cx, spec.fy, spec.fx) == ("ensenso", 400.5, 1000.0,
                                                      get_sensor("ensenso").fx)
    small = tiny(tmp_path, "test", 1, views=1)
    small.engine = replace(small.engine, sensor=spec)
    render_dataset(small)
    (scene_dir,) = list_robi_scenes(tmp_path, "Gear", "ensenso")
    (view,) = read_robi_scene(scene_dir, "ensenso").views
    np.testing.assert_allclose(view.K, spec.K(0.1))
    assert not np.allclose(view.K, get_sensor("ensenso").K(0.1))


@pytest.mark.slow
def test_two_workers_match_one_worker(tmp_path):
    one = render_dataset(tiny(tmp_path / "a", "train", 3), progress=False)
    cfg = tiny(tmp_path / "b", "train", 3)
    cfg.workers = 2
    two = render_dataset(cfg, progress=False)
    assert two.generated == [0, 1, 2]
    assert_same_files(_snapshot(one.output_dir), _snapshot(two.output_dir))
    shutil.rmtree(tmp_path)
