"""Typed training configs and their YAML files (dkpmv/training/config.py,
dkpmv/training/detector_config.py, configs/train.yaml, configs/train_detector.yaml)."""

from __future__ import annotations

import pytest
import yaml
from hydra.errors import ConfigCompositionException
from training_helpers import REPO, compose_config

from dkpmv.configs import typed_config
from dkpmv.models import KeypointNetConfig, register_model_schema
from dkpmv.training.config import (
    DataConfig,
    KeypointTrainerConfig,
    TrainingSetConfig,
    register_configs,
)
from dkpmv.training.detector_config import (
    DetectorAugmentConfig,
    DetectorDataConfig,
    DetectorTrainerConfig,
)
from dkpmv.training.detector_config import register_configs as register_detector_configs

CONFIGS = REPO / "configs"

register_configs()
register_detector_configs()
register_model_schema()


def test_configs_validate_and_name_the_field():
    with pytest.raises(ValueError, match="trainer.amp_dtype"):
        KeypointTrainerConfig(amp_dtype="float8")
    with pytest.raises(ValueError, match="trainer.batch_size"):
        KeypointTrainerConfig(batch_size=0)
    with pytest.raises(ValueError, match="data.val_fraction"):
        DataConfig(val_fraction=1.0)
    with pytest.raises(ValueError, match="trainer.batch_size"):
        DetectorTrainerConfig(batch_size=0)
    with pytest.raises(ValueError, match="data.train_size"):
        DetectorDataConfig(train_size=(100, 64))
    with pytest.raises(ValueError, match="data.augment.gamma"):
        DetectorAugmentConfig(gamma=(2.0, 1.0))
    with pytest.raises(ValueError, match="data.augment"):
        DetectorDataConfig(augment={"gamma_probb": 0.5})
    assert DetectorDataConfig(augment={"gamma_prob": 0.1}).augment.gamma_prob == 0.1
    with pytest.raises(ValueError, match=r"trainer: unknown key\(s\) \['max_stepz'\]"):
        typed_config(KeypointTrainerConfig, {"max_stepz": 3}, "trainer")
    assert typed_config(KeypointTrainerConfig, {"betas": [0.8, 0.9]}, "trainer").betas == (0.8,
                                                                                             0.9)


@pytest.mark.parametrize("name", ["train", "train_detector"])
def test_yaml_restates_no_schema_default(name):
    """The schema's defaults are the truth: the YAML holds the defaults list and Hydra's
    settings only, so a value cannot drift between the two (data.min_visibility did)."""
    node = yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())
    assert set(node) == {"defaults", "hydra"}


def test_training_defaults_are_the_shipped_weights_settings():
    cfg = compose_config("train", [])
    assert cfg.data.min_visibility == DataConfig().min_visibility == 0.3
    assert cfg.sat is True and cfg.resume is False and cfg.model.gnn == "attention"
    det = compose_config("train_detector", [])
    assert det.data.min_visibility == 0.3 and det.trainer.max_steps == 6000
    assert list(det.data.train_size) == [256, 256]


@pytest.mark.parametrize("model", ["tiny", "full"])
def test_gnn_switch_reaches_the_model_config(model):
    cfg = compose_config("train", [f"model={model}", "data.num_keypoints=128", "gnn=edgeconv"])
    trainer = typed_config(KeypointTrainerConfig, cfg.trainer, "trainer")
    assert trainer.max_steps == 20000
    model_cfg = KeypointNetConfig(**{**cfg.model, "num_keypoints": cfg.data.num_keypoints})
    assert model_cfg.gnn == "edgeconv"


def test_configs_reject_typos_at_composition():
    for name, typo in [("train", "trainer.max_stepz=3"), ("train", "data.num_keypoint=3"),
                       ("train_detector", "trainer.max_stepz=3"),
                       ("train_detector", "model.widthz=[8,8,8,8]")]:
        with pytest.raises(ConfigCompositionException):
            compose_config(name, [typo])


@pytest.mark.parametrize("name", ["train", "train_detector"])
def test_sensor_override_reaches_the_training_set(name, tmp_path, monkeypatch):
    """``sensor.cx=...`` on a training run reaches the spec of the run (run_sensor) and the
    EngineConfig of the training set it renders when there is none."""
    import dkpmv.data.synthetic.engine as engine_mod
    from dkpmv.data.sensors import get_sensor
    from dkpmv.training.data import ensure_training_set, run_object, run_sensor

    cfg = compose_config(name, ["sensor.cx=400.5", "sensor.cy=500"])
    spec = run_sensor(cfg)
    assert (spec.name, spec.cx, spec.cy, spec.fx) == ("ensenso", 400.5, 500.0,
                                                      get_sensor("ensenso").fx)
    seen = []
    monkeypatch.setattr(engine_mod, "render_dataset", lambda config: seen.append(config))
    data = TrainingSetConfig(root=str(tmp_path), render_engine={"scene": {"min_instances": 2}})
    with pytest.raises(RuntimeError, match="wrote no complete frame"):
        ensure_training_set(data, run_object(cfg)[0], spec)
    (config,) = seen
    assert config.engine.sensor == spec and config.engine.scene.min_instances == 2
    assert config.engine.render.scale == data.render_scale
    with pytest.raises(ValueError, match=r"data.render_engine: unknown key\(s\) \['sensor'\]"):
        ensure_training_set(TrainingSetConfig(root=str(tmp_path),
                                              render_engine={"sensor": "realsense"}),
                            run_object(cfg)[0], spec)
