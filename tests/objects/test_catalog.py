import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from omegaconf import OmegaConf
from scipy.spatial.distance import pdist

from dkpmv.objects import OBJECT_NAMES, ObjectModel, get_object, resolve_name
from dkpmv.objects import keypoints as kpmod
from dkpmv.objects.cad import build_procedural_mesh
from dkpmv.objects.catalog import read_models_info
from dkpmv.objects.checks import point_surface_distance
from dkpmv.objects.config import ObjectConfig, object_config
from dkpmv.objects.models_info import export_models, write_models, write_models_info

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "object"


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh keypoint cache (disk and memory)."""
    monkeypatch.setenv("DKPMV_CACHE", str(tmp_path / "cache"))
    kpmod.clear_memory_cache()
    yield tmp_path / "cache" / "keypoints"
    kpmod.clear_memory_cache()  # nothing read from the temporary cache outlives the test


def test_names_and_ids():
    assert list(OBJECT_NAMES.values()) == [
        "Tube_fitting", "Chrome_screw", "Eye_bolt", "Gear", "Zigzag", "DIN_connector",
        "DSub_connector"]
    for i, (short, robi) in enumerate(OBJECT_NAMES.items()):
        assert resolve_name(robi) == resolve_name(robi.upper()) == short
        obj = get_object(robi)
        assert obj is get_object(short)  # cached
        assert (obj.name, obj.robi_name, obj.obj_id) == (short, robi, i + 1)


def test_unknown_name_lists_valid_ones():
    with pytest.raises(ValueError, match="unknown object 'bolt'") as err:
        get_object("bolt")
    for short, robi in OBJECT_NAMES.items():
        assert short in str(err.value) and robi in str(err.value)


@pytest.mark.parametrize("name", list(OBJECT_NAMES))
def test_procedural_mesh_is_a_plausible_solid(name):
    obj = get_object(name)
    mesh = obj.mesh
    assert isinstance(obj, ObjectModel) and obj.source == "procedural"
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    # ROBI parts are a few centimetres; the frame is centred on the bounding box.
    assert 25.0 < obj.diameter < 60.0
    assert np.all(mesh.extents > 5.0) and np.all(mesh.extents < 55.0)
    np.testing.assert_allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-6)
    assert obj.diameter == pytest.approx(pdist(mesh.vertices).max())
    # Deterministic: a rebuild gives the same mesh.
    again = build_procedural_mesh(name)
    np.testing.assert_array_equal(again.vertices, mesh.vertices)
    np.testing.assert_array_equal(again.faces, mesh.faces)


def test_keypoints_on_surface_deterministic_and_cached(cache):
    obj = get_object("zigzag")
    kp = obj.keypoints(64)
    assert kp.shape == (64, 3) and kp.dtype == np.float64
    assert point_surface_distance(kp, obj.mesh.vertices, obj.mesh.faces).max() < 1e-6
    files = list(cache.glob("zigzag_*_n64_*.npy"))
    assert len(files) == 1
    # the algorithm version is part of the key: older code's caches are never read back
    assert files[0].name.endswith(f"_v{kpmod.ALGORITHM_VERSION}.npy")
    # Memory cache returns copies; the disk cache gives the same values after a restart.
    kp[:] = 0.0
    again = obj.keypoints(64)
    assert not np.all(again == 0.0)
    kpmod.clear_memory_cache()
    np.testing.assert_array_equal(obj.keypoints(64), again)
    # Equal to a fresh computation, and nested: the first 32 of 64 are the 32.
    fresh = kpmod.compute_keypoints(obj.mesh.vertices, obj.mesh.faces, 64)
    np.testing.assert_array_equal(fresh, again)
    np.testing.assert_array_equal(obj.keypoints(32), again[:32])
    assert not np.allclose(obj.keypoints(64, seed=1), again)


def test_corrupt_cache_entry_is_recomputed(cache):
    obj = get_object("gear")
    kp = obj.keypoints(32)
    path = next(cache.glob("gear_*_n32_*.npy"))
    path.write_bytes(b"garbage")
    kpmod.clear_memory_cache()
    np.testing.assert_array_equal(obj.keypoints(32), kp)
    np.testing.assert_array_equal(np.load(path), kp)


@pytest.mark.parametrize("n", [32, 64, 128, 256, 512])
def test_keypoints_spread(cache, n):
    obj = get_object("din_connector")
    kp = obj.keypoints(n)
    assert len(np.unique(kp, axis=0)) == n
    rng = np.random.default_rng(0)
    dense, _ = kpmod.sample_surface_points(obj.mesh.vertices, obj.mesh.faces, 20000, rng)
    rand = [pdist(dense[rng.choice(len(dense), n, replace=False)]).min() for _ in range(5)]
    assert pdist(kp).min() > max(rand)


def test_keypoint_count_errors(cache):
    with pytest.raises(ValueError, match="n"):
        get_object("gear").keypoints(0)
    with pytest.raises(ValueError, match="n"):
        get_object("gear").keypoints(2.5)


def test_models_info_round_trip(tmp_path):
    path = write_models_info(tmp_path / "models_info.json")
    info = read_models_info(path)
    assert sorted(info) == list(range(1, 8))
    for name in OBJECT_NAMES:
        obj = get_object(name)
        entry = info[obj.obj_id]
        assert entry["diameter"] == pytest.approx(obj.diameter)
        lo, hi = obj.mesh.bounds
        np.testing.assert_allclose([entry["min_x"], entry["min_y"], entry["min_z"]], lo)
        np.testing.assert_allclose([entry["size_x"], entry["size_y"], entry["size_z"]], hi - lo)
        syms = entry.get("symmetries_discrete", [])
        assert len(syms) == len(obj.symmetries_discrete)
        assert all(len(s) == 16 for s in syms)
        if syms:
            np.testing.assert_allclose(np.reshape(syms, (-1, 4, 4)),
                                       np.stack(obj.symmetries_discrete))
    assert not list(tmp_path.glob("*.tmp"))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"1": {"diameter": 3.0}}))
    with pytest.raises(ValueError, match="min_x"):
        read_models_info(bad)


def test_real_stl_is_used_when_present(tmp_path):
    # A small box stands in for a real ROBI Zigzag.stl (mm, its own frame kept as is).
    box = trimesh.creation.box(extents=[30.0, 10.0, 4.0])
    box.apply_translation([5.0, 0.0, 0.0])
    box.export(tmp_path / "Zigzag.stl")
    obj = get_object("zigzag", models_root=tmp_path)
    assert obj.source == str(tmp_path / "Zigzag.stl")
    np.testing.assert_allclose(obj.mesh.bounds, [[-10.0, -5.0, -2.0], [20.0, 5.0, 2.0]])
    assert obj.diameter == pytest.approx(np.linalg.norm([30.0, 10.0, 4.0]))
    assert obj.keypoints(16).shape == (16, 3)
    # Missing file: the procedural model.
    assert get_object("gear", models_root=tmp_path) is get_object("gear")
    # A symmetric object without models_info.json keeps the catalogue symmetries, warning.
    box.export(tmp_path / "Gear.stl")
    with pytest.warns(UserWarning, match="models_info.json"):
        gear = get_object("gear", models_root=tmp_path)
    assert gear.source.endswith("Gear.stl") and gear.symmetric


def test_write_models_merges_or_replaces_the_folder_listing(tmp_path):
    """The renderer adds one object at a time to ``<root>/models`` (merge); the export
    script lists exactly what it exported. Entries stay sorted by obj_id either way."""
    write_models(tmp_path, [get_object("zigzag")], merge=True)
    path = write_models(tmp_path, [get_object("gear")], merge=True)
    assert list(json.loads(path.read_text())) == ["4", "5"]
    assert path.read_text().endswith("}\n")
    assert sorted(p.name for p in tmp_path.glob("*.stl")) == ["Gear.stl", "Zigzag.stl"]
    assert sorted(read_models_info(write_models(tmp_path, [get_object("gear")]))) == [4]
    path.write_text('{"x": {}}')
    with pytest.raises(ValueError, match="models_info.json"):
        write_models(tmp_path, [get_object("gear")], merge=True)


def test_exported_models_reload_with_their_symmetries(tmp_path):
    export_models(tmp_path, ["eye_bolt", "dsub_connector"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in ("eye_bolt", "dsub_connector"):
            proc = get_object(name)
            real = get_object(name, models_root=tmp_path)
            assert real.source.endswith(f"{proc.robi_name}.stl")
            assert real.mesh.is_watertight
            np.testing.assert_allclose(real.mesh.bounds, proc.mesh.bounds, atol=1e-5)
            np.testing.assert_allclose(real.symmetry_transforms(), proc.symmetry_transforms())


@pytest.mark.parametrize("name", list(OBJECT_NAMES))
def test_object_yaml_validates_and_loads(name):
    node = OmegaConf.load(CONFIG_DIR / f"{name}.yaml")
    cfg = object_config(node)
    assert isinstance(cfg, ObjectConfig) and cfg.name == name
    assert get_object(cfg.name).symmetric == cfg.symmetric


def test_object_config_errors():
    node = OmegaConf.load(CONFIG_DIR / "gear.yaml")
    with pytest.raises(ValueError, match="nme"):
        object_config(OmegaConf.merge(node, {"nme": "gear"}))
    with pytest.raises(ValueError, match="obj_id"):
        object_config(OmegaConf.merge(node, {"obj_id": 3}))
    with pytest.raises(ValueError, match="symmetric"):
        object_config(OmegaConf.merge(node, {"symmetric": False}))


def test_write_models_info_script(tmp_path):
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[2] / "scripts" / "write_models_info.py"
    out = tmp_path / "models"
    subprocess.run([sys.executable, str(script), f"out_dir={out}", "objects=[gear,zigzag]",
                    f"hydra.run.dir={tmp_path / 'hydra'}"], check=True, capture_output=True)
    assert sorted(p.name for p in out.glob("*.stl")) == ["Gear.stl", "Zigzag.stl"]
    assert sorted(read_models_info(out / "models_info.json")) == [4, 5]


def test_symmetric_keypoints_are_orbits(cache):
    """FPS keypoints of a discretely symmetric part are whole orbits of its group: every
    element permutes them exactly, but for the N mod |G| last ones."""
    from dkpmv.pose.symmetry import symmetry_permutations

    for name in ("gear", "tube_fitting", "eye_bolt"):
        obj = get_object(name)
        G = obj.symmetry_transforms()
        kp = obj.keypoints(128)
        assert point_surface_distance(kp, obj.mesh.vertices, obj.mesh.faces).max() < 1e-6
        _, dist = symmetry_permutations(kp, G)
        exact = (dist < 1e-6).all(axis=0)
        assert exact.sum() == 128 - 128 % len(G)
        assert len(np.unique(np.round(kp, 6), axis=0)) == 128
    assert kpmod.keypoint_symmetries(get_object("zigzag")) is None


def test_canonical_pose_of_an_object_without_symmetries_is_the_pose():
    """Callers (the oracle, the crop dataset) need not check ``symmetric`` first."""
    import dataclasses

    plain = dataclasses.replace(get_object("gear"), symmetries_discrete=[],
                                symmetries_continuous=[])
    assert not plain.symmetric
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, 3] = [[1.0, 2.0, 500.0], [3.0, -4.0, 600.0], [0.0, 0.0, 700.0]]
    canon = plain.canonical_pose(T)
    np.testing.assert_array_equal(canon.T_canon, T)
    np.testing.assert_array_equal(canon.S, np.tile(np.eye(4), (3, 1, 1)))
    single = plain.canonical_pose(T[0])
    assert single.T_canon.shape == single.S.shape == (4, 4)
