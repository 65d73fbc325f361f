"""Typed configs of the training runs (they back ``configs/train.yaml`` through the
ConfigStore, and the shared parts back ``configs/train_detector.yaml`` too).

- :class:`TrainerConfig`: optimisation, logging, checkpointing, time budget and device,
  shared by both loops (:mod:`dkpmv.training.loop`); :class:`KeypointTrainerConfig` adds
  the keypoint network's mixed precision and validation batching.
- :class:`TrainingSetConfig`: where a synthetic training set lives, the scene split and
  the small set rendered when it is missing; :class:`DataConfig` adds how keypoint crops
  are made (the dataset's ``CropConfig``).
- :class:`TrainConfig`: the schema of ``configs/train.yaml`` (the model and loss nodes are
  ``KeypointNetConfig`` / ``LossConfig`` fields).

The dataclass defaults are the truth: the YAML files restate none of them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from dkpmv.data.crops import CropConfig
from dkpmv.models.config import LossConfig
from dkpmv.paths import PathsConfig

#: ``data.root`` of the training schemas: the synthetic sets under the ``paths`` group.
SYNTHETIC_ROOT = "${paths.data_root}/synthetic"

__all__ = [
    "DataConfig",
    "KeypointTrainerConfig",
    "TrainConfig",
    "TrainerConfig",
    "SYNTHETIC_ROOT",
    "TrainingSetConfig",
    "register_configs",
]


@dataclass
class TrainerConfig:
    """Optimisation, logging and checkpointing of one training run (both loops).

    Attributes:
        max_steps: optimiser steps of the whole run (defines the LR schedule).
        batch_size: samples per step *per process* (global batch = batch_size x world size).
        lr: peak learning rate of AdamW.
        weight_decay: AdamW decoupled weight decay.
        warmup_steps: linear warm-up from 0 to ``lr``.
        min_lr_ratio: the cosine decays from ``lr`` to ``min_lr_ratio * lr`` at max_steps.
        betas: AdamW betas.
        grad_clip: max global L2 norm of the gradients; <= 0 disables clipping.
        amp: mixed precision on CUDA (ignored on CPU, where training is float32).
        num_workers: DataLoader worker processes (0 = load in the main process).
        num_threads: intra-op CPU threads of torch (``torch.set_num_threads``); None =
            torch's default. On a loaded machine 1 can be 10-100x faster than spinning
            OpenMP threads that compete for the same cores.
        log_every: steps between scalar logs (loss terms, LR, throughput).
        val_every: steps between validations (and best.pt updates); 0 = only at the end.
        ckpt_every: steps between last.pt writes; 0 = only at the end.
        max_time_min: wall-clock budget of this invocation's training loop in minutes
            (data rendering and setup not counted); training validates, checkpoints and
            stops when it is spent. None = no limit.
        time_schedule: with ``max_time_min``, the LR schedule follows the larger of the
            step and the elapsed fraction of the budget (:func:`~dkpmv.training.schedule.
            budget_step`), so a run stopped by time ends at the annealed LR; False = by
            step only. Runs with a budget are then not bit-exact on resume (the schedule
            depends on wall time).
        stop_at_step: end this invocation after this step, checkpointing, without changing
            the schedule (chunked training on preemptible machines; continue with
            ``resume=true``). None = run to max_steps.
        seed: seeds model init, data order, augmentation and dropout.
        device: "auto" (cuda when present, else cpu), "cpu", "cuda" or "cuda:<i>".
        num_panels: validation samples drawn to TensorBoard.
        deterministic: ask torch for deterministic kernels (slower on GPU).
        compile: run the training forward through ``torch.compile`` (validation and the
            checkpoints use the plain module, which shares its parameters). On the 2-core
            CPU a ``model=tiny`` step of 16 crops takes 239 instead of 454 ms after ~90 s
            of compilation (docs/benchmarks.md, "A faster CPU step"); off by
            default because the compilation costs more than a short run gains.
    """

    max_steps: int = 20000
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 500
    min_lr_ratio: float = 0.01
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float = 5.0
    amp: bool = True
    num_workers: int = 2
    num_threads: int | None = None
    log_every: int = 20
    val_every: int = 500
    ckpt_every: int = 500
    max_time_min: float | None = None
    time_schedule: bool = True
    stop_at_step: int | None = None
    seed: int = 0
    device: str = "auto"
    num_panels: int = 8
    deterministic: bool = False
    compile: bool = False

    def __post_init__(self) -> None:
        for name in ("max_steps", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"trainer.{name}: expected >= 1, got {getattr(self, name)}")
        for name in ("warmup_steps", "num_workers", "log_every", "val_every", "ckpt_every",
                     "num_panels"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"trainer.{name}: expected >= 0, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"trainer.lr: expected > 0, got {self.lr}")
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ValueError(f"trainer.min_lr_ratio: expected in [0, 1], got {self.min_lr_ratio}")
        if self.device != "auto" and not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ValueError("trainer.device: expected 'auto', 'cpu', 'cuda' or 'cuda:<i>', "
                             f"got {self.device!r}")
        if self.stop_at_step is not None and int(self.stop_at_step) < 1:
            raise ValueError(
                f"trainer.stop_at_step: expected >= 1 or null, got {self.stop_at_step}")


@dataclass
class KeypointTrainerConfig(TrainerConfig):
    """:class:`TrainerConfig` of the keypoint network, plus:

    Attributes:
        amp_dtype: "bfloat16" (no loss scaling) or "float16" (with a GradScaler); bfloat16
            falls back to float16 on GPUs without bf16 support.
        val_batch_size: crops per validation batch (None = batch_size).
        val_max_crops: cap on validation crops (None = the whole validation split).
    """

    amp_dtype: str = "bfloat16"
    val_batch_size: int | None = None
    val_max_crops: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.amp_dtype not in ("bfloat16", "float16"):
            raise ValueError(
                f"trainer.amp_dtype: expected 'bfloat16' or 'float16', got {self.amp_dtype!r}")


@dataclass
class TrainingSetConfig:
    """An object's synthetic training set and the small one rendered when it is missing.

    Attributes:
        root: folder holding the ``<Obj>_synthetic`` training sets (relative to the CWD;
            ``<Obj>_synthetic_<sensor>`` for a sensor other than the Ensenso). The run
            schemas default it to ``<paths.data_root>/synthetic`` (:data:`SYNTHETIC_ROOT`).
        models_root: retired, an error when set: the meshes are ``paths.models_root``
            (:func:`dkpmv.training.data.run_object`).
        val_fraction: fraction of the *scenes* held out for validation (at least one).
        render_if_missing: render a small training set when the object's training folder
            has no complete frame.
        render_scenes: scenes of that small set.
        render_views: views per scene of that small set.
        render_scale: image resolution scale of that small set (CPU-friendly).
        render_workers: renderer processes for that small set.
        render_engine: further ``dkpmv.data.synthetic.config.EngineConfig`` fields for that
            small set (nested, e.g. ``{scene: {max_instances: 8}}``; not ``sensor``: the
            set is rendered with the run's ``cfg.sensor``, overrides applied).
        frame_cache_mb: decoded training and validation frames kept in memory, per
            process, up to this many MB (:class:`dkpmv.data.frame_cache.FrameCache`; 0 =
            read every item's PNGs from disk). A 640x512 frame takes 1.6 MB (RGB image,
            16-bit ids), so the default holds a 200-pile, 4-view set (800 frames);
            decoding the PNGs was ~60 % of a keypoint crop's cost (19 -> 6.7 ms per crop
            on the reference CPU).
    """

    root: str = "data/synthetic"
    models_root: str | None = None
    val_fraction: float = 0.1
    render_if_missing: bool = True
    render_scenes: int = 20
    render_views: int = 4
    render_scale: float = 0.5
    render_workers: int = 2
    render_engine: dict[str, Any] = field(default_factory=dict)
    frame_cache_mb: float = 1536.0

    def __post_init__(self) -> None:
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"data.val_fraction: expected in (0, 1), got {self.val_fraction}")
        if not self.frame_cache_mb >= 0:
            raise ValueError(f"data.frame_cache_mb: expected >= 0, got {self.frame_cache_mb}")


@dataclass
class DataConfig(TrainingSetConfig):
    """:class:`TrainingSetConfig` plus how the keypoint network's crops are made.

    Attributes:
        num_keypoints: N, the FPS model keypoints the network predicts; None = the model
            config's value.
        crop_size: crop side in pixels; None = the model config's value.
        levels: bit levels L of the 2^L grid; None = the model config's value.
        enlarge, jitter, augment, min_visibility, n_continuous: the
            :class:`dkpmv.data.crops.CropConfig` fields of the same name, defaults taken
            from it (declared here so ``data.<field>=...`` is a typed override); validation
            crops are never jittered nor augmented; ``n_continuous`` also sets the
            symmetry-aware validation error's steps.
        crop_overrides: further ``dkpmv.data.crops.CropConfig`` fields (e.g.
            ``jitter_scale``, ``augmentation``), passed through verbatim.
    """

    num_keypoints: int | None = None
    crop_size: int | None = None
    levels: int | None = None
    enlarge: float = CropConfig.enlarge
    jitter: float = CropConfig.jitter
    augment: bool = CropConfig.augment
    min_visibility: float = CropConfig.min_visibility
    n_continuous: int = CropConfig.n_continuous
    crop_overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.num_keypoints is not None and int(self.num_keypoints) < 1:
            raise ValueError(f"data.num_keypoints: expected >= 1 or null, got {self.num_keypoints}")


@dataclass
class TrainConfig:
    """Schema of configs/train.yaml (object/model/sensor are their groups' own nodes).

    Attributes:
        object: the ``configs/object`` node (``name`` = short object name).
        model: the ``configs/model`` node (fields of ``KeypointNetConfig``).
        sensor: the ``configs/sensor`` node.
        sat: symmetry-aware training labels (canonical pose) for symmetric objects.
        gnn: node update of the keypoint graph, "attention" or "edgeconv"; the model
            nodes read it (``model.gnn: ${gnn}``).
        resume: false, true (``<run_dir>/last.pt``) or a checkpoint path.
        run_dir: stable output folder; None = the Hydra run dir.
        trainer: :class:`KeypointTrainerConfig`.
        data: :class:`DataConfig` (``root`` = ``<paths.data_root>/synthetic``).
        loss: the loss weights (``dkpmv.models.LossConfig``).
        paths: the ``configs/paths`` node (:class:`dkpmv.paths.PathsConfig`): the meshes
            are ``paths.models_root``.
    """

    object: Any = None
    model: Any = None
    sensor: Any = None
    sat: bool = True
    gnn: str = "attention"
    resume: Any = False
    run_dir: str | None = None
    trainer: KeypointTrainerConfig = field(default_factory=KeypointTrainerConfig)
    data: DataConfig = field(default_factory=lambda: DataConfig(root=SYNTHETIC_ROOT))
    loss: LossConfig = field(default_factory=LossConfig)
    paths: PathsConfig = field(default_factory=PathsConfig)


def register_configs() -> None:
    """Register :class:`TrainConfig` as ``train_schema`` (and the ``sensor`` and ``paths``
    groups' schemas) so typos fail at composition."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.data.sensors import register_configs as register_sensors
    from dkpmv.paths import register_configs as register_paths

    ConfigStore.instance().store(name="train_schema", node=TrainConfig)
    register_sensors()
    register_paths()
