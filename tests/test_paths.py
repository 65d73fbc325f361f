"""The ``paths`` group (dkpmv.paths): one spelling of the meshes (``paths.models_root``) in
every app, the data/outputs roots interpolated from it with the old defaults and CLI keys
still working, and the retired spellings failing with a message naming the new key."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from config_helpers import compose_config
from omegaconf import OmegaConf

from dkpmv.paths import check_moved_keys

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = {"train": "train.py", "train_detector": "train_detector.py",
           "render_synthetic": "render_synthetic.py", "show_keypoints": "show_keypoints.py",
           "export_weights": "export_weights.py", "write_models_info": "write_models_info.py",
           "eval_robi": "eval_robi.py", "infer": "infer.py", "show_dataset": "show_dataset.py",
           "bench_solver": "bench_solver.py"}
MOVED = "moved to paths.models_root"


def _compose(config: str, overrides=(), hydra_config: bool = False):
    spec = importlib.util.spec_from_file_location(f"script_{Path(SCRIPTS[config]).stem}",
                                                  ROOT / "scripts" / SCRIPTS[config])
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # registers the app's schemas
    spec.loader.exec_module(module)
    return compose_config(config, overrides, return_hydra_config=hydra_config)


def _run_dir(cfg) -> str:
    return str(cfg.hydra.run.dir)


# ------------------------------------------------------------------ paths.models_root
def test_every_app_reads_paths_models_root(tmp_path):
    from dkpmv.data.synthetic.render_synthetic import dataset_config
    from dkpmv.show_keypoints import config_from_node
    from dkpmv.training.data import run_object

    root = str(tmp_path / "models")
    for app in ("train", "train_detector"):
        obj, models_root = run_object(_compose(app, [f"paths.models_root={root}"]))
        assert (obj.name, models_root) == ("gear", root)
        assert run_object(_compose(app))[1] is None  # default: procedural CAD
    assert dataset_config(_compose("render_synthetic",
                                   [f"paths.models_root={root}"])).models_root == root
    assert dataset_config(_compose("render_synthetic")).models_root is None
    node = _compose("show_keypoints", [f"paths.models_root={root}"])
    assert config_from_node(node).paths.models_root == root


def test_object_nodes_are_identity_only():
    for path in sorted((ROOT / "configs" / "object").glob("*.yaml")):
        assert set(OmegaConf.load(path)) == {"name", "robi_name", "obj_id", "symmetric"}, path


@pytest.mark.parametrize("app, override", [
    ("train", "data.models_root=/x"), ("train", "+object.models_root=/x"),
    ("train_detector", "data.models_root=/x"), ("train_detector", "+object.models_root=/x")])
def test_training_retired_models_root_keys_name_paths_models_root(app, override):
    from dkpmv.training.data import run_object

    with pytest.raises(ValueError, match=MOVED):
        run_object(_compose(app, [override]))


def test_retired_models_root_keys_fail_in_every_app(tmp_path):
    from dkpmv.data.synthetic.render_synthetic import dataset_config
    from dkpmv.eval.runner import plan_jobs
    from dkpmv.infer import infer_scene
    from dkpmv.objects.config import object_config, write_models_info_main
    from dkpmv.show_keypoints import config_from_node

    old = "+object.models_root=/x"
    with pytest.raises(ValueError, match=MOVED):
        dataset_config(_compose("render_synthetic", [old]))
    with pytest.raises(ValueError, match=MOVED):
        config_from_node(_compose("show_keypoints", [old]))
    with pytest.raises(ValueError, match=MOVED):
        plan_jobs(_compose("eval_robi", ["object=gear", old]))
    with pytest.raises(ValueError, match=MOVED):
        infer_scene(_compose("infer", ["scene=/nowhere", old]), tmp_path / "infer")
    with pytest.raises(ValueError, match=MOVED):
        write_models_info_main(_compose("write_models_info", ["models_root=/x"]))
    # an object yaml of the old form: a set models_root names the new key, a null one is
    # dropped (the node is identity only)
    gear = OmegaConf.load(ROOT / "configs" / "object" / "gear.yaml")
    with pytest.raises(ValueError, match=MOVED):
        object_config(OmegaConf.merge(gear, {"models_root": "/x"}))
    assert object_config(OmegaConf.merge(gear, {"models_root": None})).name == "gear"
    # without "+" Hydra itself refuses the key, naming it
    with pytest.raises(Exception, match="object.models_root"):
        _compose("train", ["object.models_root=/x"])


def test_check_moved_keys_names_the_new_key():
    check_moved_keys({"data": {"models_root": None}, "object": "gear"})  # unset: fine
    with pytest.raises(ValueError, match=r"data.models_root=/m: this key moved to "
                                         r"paths.models_root .*pass paths.models_root=/m"):
        check_moved_keys({"data": {"models_root": "/m"}})


# ------------------------------------------------------------------ data / outputs roots
DEFAULTS = {  # app -> (key, default value before the paths group, CLI override)
    "train": ("data.root", "data/synthetic"),
    "train_detector": ("data.root", "data/synthetic"),
    "render_synthetic": ("output_root", "data/synthetic"),
    "show_keypoints": ("data_root", "data/synthetic"),
    "show_dataset": ("root", "data/synthetic"),
    "write_models_info": ("out_dir", "data/models"),
}
RUN_DIRS = {  # app -> hydra.run.dir below outputs_root, before the timestamp
    "train": "train/gear", "train_detector": "train_detector/gear",
    "show_keypoints": "show_keypoints/gear", "export_weights": "export_weights",
    "show_dataset": "show_dataset/gear",
    "write_models_info": "write_models_info",
}


@pytest.mark.parametrize("app", sorted(DEFAULTS))
def test_data_roots_keep_their_defaults_follow_paths_and_their_keys(app, tmp_path):
    key, default = DEFAULTS[app]
    assert OmegaConf.select(_compose(app), key) == default
    moved = OmegaConf.select(_compose(app, [f"paths.data_root={tmp_path}"]), key)
    assert moved == f"{tmp_path}/{Path(default).name}"
    assert OmegaConf.select(_compose(app, [f"{key}=/mine"]), key) == "/mine"


@pytest.mark.parametrize("app", sorted(RUN_DIRS))
def test_outputs_follow_paths_outputs_root(app, tmp_path):
    assert _run_dir(_compose(app, hydra_config=True)).startswith(f"outputs/{RUN_DIRS[app]}/")
    moved = _compose(app, [f"paths.outputs_root={tmp_path}"], hydra_config=True)
    assert _run_dir(moved).startswith(f"{tmp_path}/{RUN_DIRS[app]}/")


def test_output_files_follow_paths(tmp_path):
    sk = _compose("show_keypoints")
    assert sk.out == "outputs/show_keypoints/gear/keypoints.png"
    assert _compose("show_keypoints", ["out=/x.png"]).out == "/x.png"
    assert _compose("show_keypoints", [f"paths.outputs_root={tmp_path}"]).out == \
        f"{tmp_path}/show_keypoints/gear/keypoints.png"
    ex = _compose("export_weights", [f"paths.outputs_root={tmp_path}", "paths.weights=/w"])
    assert (ex.run, ex.weights_dir) == (f"{tmp_path}/train/gear/zoo_tiny", "/w")
    assert _compose("export_weights").weights_dir is None
    assert _compose("show_dataset").out == "outputs/show_dataset/gear.png"
    assert _compose("show_dataset", [f"paths.outputs_root={tmp_path}", "object=zigzag"]).out \
        == f"{tmp_path}/show_dataset/zigzag.png"
    assert _compose("bench_solver").output_dir == "outputs/bench_solver"
    assert _compose("bench_solver", [f"paths.outputs_root={tmp_path}"]).output_dir == \
        f"{tmp_path}/bench_solver"
    assert _run_dir(_compose("render_synthetic", [f"paths.outputs_root={tmp_path}"],
                             hydra_config=True)).startswith(f"{tmp_path}/")
