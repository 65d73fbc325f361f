"""Every shipped config composes, and every `_target_` group option instantiates.

Top-level configs are composed the way their script composes them (the script module is
imported so that its ConfigStore schemas are registered); group options with a
``_target_`` (detector, matching, solver) are instantiated into their components.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from config_helpers import compose_config
from hydra.utils import instantiate
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"

#: top-level config -> the script that runs it (imported for its schema registrations)
TOP_LEVEL = {
    "train": "train.py",
    "train_detector": "train_detector.py",
    "eval_robi": "eval_robi.py",
    "infer": "infer.py",
    "render_synthetic": "render_synthetic.py",
    "ablations": "ablation.py",
    "bench_solver": "bench_solver.py",
    "bench_model": "bench_model.py",
    "demo": "demo.py",
    "ladder": "ladder.py",
    "export_weights": "export_weights.py",
    "show_keypoints": "show_keypoints.py",
    "show_dataset": "show_dataset.py",
    "write_models_info": "write_models_info.py",
    "error_axes": "error_axes.py",
}


def _import_script(name: str) -> None:
    spec = importlib.util.spec_from_file_location(f"script_{Path(name).stem}",
                                                  ROOT / "scripts" / name)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)


def _compose(config: str, overrides=()):
    return compose_config(config, overrides)


def test_every_top_level_config_is_covered():
    shipped = {p.stem for p in CONFIGS.glob("*.yaml")}
    assert shipped == set(TOP_LEVEL), f"add new top-level configs to TOP_LEVEL: {shipped}"


@pytest.mark.parametrize("config", sorted(TOP_LEVEL))
def test_top_level_config_composes_and_resolves(config):
    _import_script(TOP_LEVEL[config])
    cfg = _compose(config)
    # Everything but Hydra's own run-time interpolations must resolve.
    OmegaConf.to_container(cfg, resolve=True)


@pytest.mark.parametrize("group", ["detector", "matching", "solver"])
def test_every_group_option_instantiates(group):
    from dkpmv.pose.schemas import register_solver_schemas
    from dkpmv.schemas import register_component_schemas

    register_solver_schemas()
    register_component_schemas()
    for path in sorted((CONFIGS / group).glob("*.yaml")):
        node = _compose(None, [f"+{group}={path.stem}"])[group]
        if "config" in node and "weights" in node.config.keys() and OmegaConf.is_missing(
                node.config, "weights"):
            # the YOLO detector needs trained weights: a clear error, not a crash
            with pytest.raises(Exception, match="weights"):
                instantiate(node)
            continue
        obj = instantiate(node)
        assert obj is not None, path


@pytest.mark.parametrize("config", ["eval_robi", "infer"])
def test_pipeline_node_is_the_pipeline_config(config):
    """eval_robi and infer get PipelineConfig's own fields and defaults (one schema,
    generated from the dataclass): overrides are typed, typos fail."""
    import dataclasses

    from dkpmv.pipeline import PipelineConfig

    _import_script(TOP_LEVEL[config])
    cfg = _compose(config, ["pipeline.score_gate_px=null", "pipeline.dedup=suppress"])
    node = OmegaConf.to_container(cfg.pipeline, resolve=True)
    PipelineConfig(**node)  # the overridden node builds the dataclass
    defaults = {f.name: f.default for f in dataclasses.fields(PipelineConfig)}
    assert set(node) == set(defaults)
    assert {k: v for k, v in OmegaConf.to_container(_compose(config).pipeline).items()} \
        == defaults
    with pytest.raises(Exception, match="score_gate"):
        _compose(config, ["pipeline.score_gate=4"])


def _defaults(path: str) -> dict:
    """``{_target_: path, <every field of that dataclass at its default>}`` (tuples as lists)."""
    import dataclasses
    import importlib

    module, _, name = path.rpartition(".")
    cls = getattr(importlib.import_module(module), name)
    fields = {f.name: (f.default_factory() if f.default_factory is not dataclasses.MISSING
                       else f.default) for f in dataclasses.fields(cls)}
    return {"_target_": path, **{k: list(v) if isinstance(v, tuple) else v
                                 for k, v in fields.items()}}


@pytest.mark.parametrize("config", ["eval_robi", "infer"])
@pytest.mark.parametrize("detector", ["gt", "learned", "yolo"])
def test_detector_and_matching_nodes_are_the_dataclass_defaults(config, detector):
    """The group YAMLs set only what differs: the composed nodes are the config dataclasses'
    defaults, key for key (what gt.yaml / default.yaml spelled out before), yolo's weights
    required (???)."""
    from dkpmv.schemas import DETECTORS, MATCHERS

    _import_script(TOP_LEVEL[config])
    cfg = _compose(config, [f"detector={detector}"])
    c = DETECTORS[detector]
    expected = {"name": detector, "_target_": c.target, "config": _defaults(c.config)}
    if detector == "yolo":
        expected["config"]["weights"] = "???"
    assert OmegaConf.to_container(cfg.detector) == expected
    m = MATCHERS["multiview"]
    assert OmegaConf.to_container(cfg.matching) == {"_target_": m.target,
                                                     "config": _defaults(m.config)}


@pytest.mark.parametrize("config", ["eval_robi", "infer"])
def test_group_overrides_are_typed_and_typos_fail_naming_the_key(config):
    _import_script(TOP_LEVEL[config])
    cfg = _compose(config, ["detector=learned", "detector.config.score_threshold=0.5",
                            "matching.config.statistic=quantile"])
    detector = instantiate(cfg.detector)
    assert detector.config.score_threshold == 0.5
    assert instantiate(cfg.matching).config.statistic == "quantile"
    for typo, key in [("detector.config.scroe_threshold=1", "scroe_threshold"),
                      ("matching.config.sampson_treshold_px=3", "sampson_treshold_px"),
                      ("detector.config.min_visibility=abc", "min_visibility")]:
        with pytest.raises(Exception, match=key):
            _compose(config, [typo])
    # an explicit append (+key=) composes, and building the component names the key
    with pytest.raises(Exception, match="scroe_threshold"):
        instantiate(_compose(config, ["+detector.config.scroe_threshold=1"]).detector)
