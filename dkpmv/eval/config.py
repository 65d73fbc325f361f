"""Schema of configs/eval_robi.yaml: :class:`EvalConfig` (registered as ``eval_schema``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from dkpmv.data.synthetic.config import SPLIT_BASE_SEED, SPLIT_VIEWS
from dkpmv.paths import PathsConfig
from dkpmv.pipeline import PipelineSchema

__all__ = ["EvalDataConfig", "EvalProtocolConfig", "EvalConfig", "register_configs"]


@dataclass
class EvalDataConfig:
    """Where the test scenes are.

    Attributes:
        robi_root: a real ROBI copy (``<root>/<Obj>/Scene_<k>/``); used when it exists.
        synthetic_root: the embedded synthetic test set (same layout), rendered on first
            use when ``render_if_missing`` (default ``<paths.data_root>/synthetic``).
        models_root: retired, an error when set: the meshes are ``paths.models_root``.
        test_scenes, test_views, test_seed, render_scale: the synthetic test set rendered
            on first use (scenes x views; scene ``i`` has seed ``test_seed + i``).
    """

    robi_root: str | None = None
    synthetic_root: str = "${paths.data_root}/synthetic"
    models_root: str | None = None
    render_if_missing: bool = True
    test_scenes: int = 10
    test_views: int = SPLIT_VIEWS["test"]
    test_seed: int = SPLIT_BASE_SEED["test"]
    render_scale: float = 0.5


@dataclass
class EvalProtocolConfig:
    """The ROBI protocol (DESIGN.md §1 step 6): see :mod:`dkpmv.eval.protocol`."""

    visibility_threshold: float = 0.75
    visibility_aggregation: str = "max"
    add_mode: str = "min_sym"


@dataclass
class EvalConfig:
    """Schema of configs/eval_robi.yaml (sensor/detector/matching/keypoints are their groups'
    nodes).

    Attributes:
        object: None (every object) or the ``configs/object`` node of one object.
        keypoints: the ``configs/keypoints`` node: ``network`` (the trained checkpoint) or
            ``oracle`` (ground-truth keypoints, :mod:`dkpmv.oracle`; no checkpoint needed).
        views: views per scene (4 or 8 in the paper); view_seed: seed of the view rule.
        solvers: solver names (keys of ``solver_configs``); the first is the main table.
        solver_configs: name -> ``configs/solver`` node (``_target_`` + config); the
            defaults list adds every shipped solver, so ``solvers=[...]`` picks among them
            and ``solver_configs.dkpmv.config.tau1_px=6`` changes one.
        checkpoint: a checkpoint (file or run folder) for a single object, or
            ``pretrained`` (the shipped weights); otherwise the newest
            ``<checkpoints_dir>/<object>/*/best.pt`` (default
            ``<paths.outputs_root>/train``), else the shipped weights.
        workers: worker processes over scenes; shard/num_shards: this run's share.
        torch_threads: intra-op torch threads per worker (None: cpu_count // workers);
            1 by default, see :func:`dkpmv.eval.runner.run_jobs`.
        device: "auto" (cuda when present) | "cpu" | "cuda".
        symmetric_fusion: give the solvers the object's symmetry group so they resolve
            each view's own SAT symmetry element (``dkpmv.pose``): None (auto) = when the
            object is symmetric and the keypoints are SAT labels (the checkpoint was
            trained with SAT, or the oracle's ``sat``); true = when it is symmetric;
            false = never (:func:`dkpmv.build.sat_symmetries`). The old strings
            "auto"/"true"/"false" still work, with a FutureWarning saying what to type
            (:func:`dkpmv.build.symmetric_fusion_setting`).
        paths: the ``configs/paths`` node (:class:`dkpmv.paths.PathsConfig`).
    """

    sensor: Any = None
    detector: Any = None
    matching: Any = None
    object: Any = None
    keypoints: Any = None
    views: int = 4
    view_seed: int = 0
    solvers: list[str] = field(default_factory=lambda: [
        "dkpmv", "dkpmv_tight", "dkpmv_no_refine", "min3p", "min3p_refine", "pnp_fusion_refine"])
    solver_configs: dict[str, Any] = field(default_factory=dict)
    checkpoint: str | None = None
    checkpoints_dir: str = "${paths.outputs_root}/train"
    symmetric_fusion: bool | str | None = None
    workers: int = 2
    torch_threads: int | None = 1
    shard: int = 0
    num_shards: int = 1
    device: str = "auto"
    data: EvalDataConfig = field(default_factory=EvalDataConfig)
    protocol: EvalProtocolConfig = field(default_factory=EvalProtocolConfig)
    pipeline: PipelineSchema = field(default_factory=PipelineSchema)
    paths: PathsConfig = field(default_factory=PathsConfig)


def register_configs() -> None:
    """Register :class:`EvalConfig` as ``eval_schema`` (and the ``keypoints``, ``sensor``,
    ``paths``, ``solver``, ``detector`` and ``matching`` groups' schemas) so typos fail at
    composition."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.data.sensors import register_configs as register_sensors
    from dkpmv.oracle import register_configs as register_keypoints
    from dkpmv.paths import register_configs as register_paths
    from dkpmv.pose.schemas import register_solver_schemas
    from dkpmv.schemas import register_component_schemas

    ConfigStore.instance().store(name="eval_schema", node=EvalConfig)
    register_keypoints()
    register_sensors()
    register_paths()
    register_solver_schemas()
    register_component_schemas()
