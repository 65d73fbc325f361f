"""Every configs/model/*.yaml composes (schema-checked) and instantiates KeypointNetSAT."""

from pathlib import Path

import numpy as np
import pytest
from config_helpers import compose_config
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from dkpmv.models import KeypointNetConfig, KeypointNetSAT, register_model_schema

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
MODEL_CONFIGS = sorted(p.stem for p in (CONFIG_DIR / "model").glob("*.yaml"))


def _compose(overrides):
    return compose_config(None, overrides, register=register_model_schema)


def test_shipped_model_configs_exist():
    assert {"tiny", "full"} <= set(MODEL_CONFIGS)


@pytest.mark.parametrize("name", MODEL_CONFIGS)
@pytest.mark.parametrize("gnn_type", ["attention", "edgeconv"])
def test_model_config_composes_and_instantiates(name, gnn_type):
    cfg = _compose([f"+model={name}", f"+gnn={gnn_type}"])
    model_cfg = OmegaConf.to_object(cfg.model)
    assert isinstance(model_cfg, KeypointNetConfig)
    assert model_cfg.gnn == gnn_type  # the top-level `gnn` switch reaches the model
    kp = np.random.default_rng(0).normal(size=(model_cfg.num_keypoints, 3)) * 30
    model = KeypointNetSAT(model_cfg, kp)
    assert len(model.refine) == model_cfg.levels - model_cfg.initial_bits
    # Parameter counts quoted in the yaml header must be current.
    header = (CONFIG_DIR / "model" / f"{name}.yaml").read_text()
    millions = sum(p.numel() for p in model.parameters()) / 1e6
    assert f"{millions:.2f} M with gnn={gnn_type}" in header


def test_model_config_typos_fail_at_composition():
    with pytest.raises(ConfigCompositionException):
        _compose(["+model=tiny", "+gnn=attention", "model.node_dimm=8"])
    cfg = _compose(["+model=tiny", "+gnn=gat"])
    with pytest.raises(ValueError, match="gnn"):
        OmegaConf.to_object(cfg.model)
