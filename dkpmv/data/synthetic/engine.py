"""Scene generation: physics pile -> camera poses -> renders -> ROBI-layout files.

Every scene is a pure function of (object mesh, config, seed): the physics, the cameras and
the appearance draw from independent streams ``default_rng([seed, stream])``, so the pile
of a test scene is the same whichever sensor renders it, and a killed run regenerates the
missing scenes bit-for-bit. Scene ``i`` of a dataset uses ``seed = base_seed + i``.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from dkpmv.data.sensors import SensorSpec, get_sensor
from dkpmv.data.synthetic.cameras import sample_camera_poses
from dkpmv.data.synthetic.config import EngineConfig
from dkpmv.data.synthetic.physics import PileResult, convex_decomposition, simulate_pile
from dkpmv.data.synthetic.writers import (
    SyntheticInstanceRecord,
    TestViewRecord,
    scene_dir_name,
    synthetic_dir_name,
    test_scene_complete,
    write_synthetic_frame,
    write_test_scene,
)

__all__ = [
    "RenderedView",
    "GeneratedScene",
    "generate_scene",
    "DatasetConfig",
    "DatasetSummary",
    "train_stems",
    "scene_complete",
    "write_scene",
    "render_dataset",
]

_PHYSICS, _CAMERAS, _APPEARANCE = 0, 1, 2


@dataclass
class RenderedView:
    """A view of a generated scene: its camera and what the renderer produced."""

    T_world_cam: np.ndarray  # (4, 4) camera -> world
    K: np.ndarray  # (3, 3) at the rendered resolution
    output: object  # dkpmv.data.synthetic.render.RenderOutput


@dataclass
class GeneratedScene:
    """One pile and its V views. ``pile.T_world_obj[i]`` is instance id ``i + 1``."""

    seed: int
    sensor: SensorSpec
    pile: PileResult
    views: list[RenderedView]


def generate_scene(mesh: trimesh.Trimesh, config: EngineConfig, seed: int, renderer=None,
                   cache_dir: Path | None = None) -> GeneratedScene:
    """Simulate a pile and render ``config.views`` views of it.

    Args:
        mesh: the part (mm, object frame).
        renderer: a :class:`~dkpmv.data.synthetic.render.PileRenderer` at the sensor's
            scaled size (created, used and closed here when None).
    """
    from dkpmv.data.synthetic.render import PileRenderer

    sensor = get_sensor(config.sensor)
    scale = config.render.scale
    K = sensor.K(scale)
    width, height = sensor.image_size(scale)
    sensor_index = 0 if sensor.name == "ensenso" else 1
    pile = simulate_pile(mesh, config.scene, np.random.default_rng([seed, _PHYSICS]),
                         cache_dir=cache_dir)
    if len(pile.T_world_obj):
        target_z = float(np.median(pile.T_world_obj[:, 2, 3]))
    else:
        target_z = 0.0
    T_world_cam = sample_camera_poses(
        config.views, config.camera, np.random.default_rng([seed, _CAMERAS, sensor_index]),
        target=np.array([0.0, 0.0, target_z]), K=K,
        aim_pixel=((width - 1) / 2.0, (height - 1) / 2.0))
    own = renderer is None
    if own:
        renderer = PileRenderer(width, height)
    elif (renderer.width, renderer.height) != (width, height):
        raise ValueError(f"renderer: size {(renderer.width, renderer.height)} does not match "
                         f"{sensor.name} at scale {scale}: {(width, height)}")
    try:
        outs = renderer.render_views(
            mesh, pile.T_world_obj, pile.bin.meshes(), K, T_world_cam, config.render,
            np.random.default_rng([seed, _APPEARANCE, sensor_index]), sensor.grayscale)
    finally:
        if own:
            renderer.close()
    views = [RenderedView(T, K, o) for T, o in zip(T_world_cam, outs)]
    return GeneratedScene(seed=seed, sensor=sensor, pile=pile, views=views)


@dataclass
class DatasetConfig:
    """A batch of scenes for one object, split and sensor.

    Attributes:
        object: short or ROBI object name (``dkpmv.objects``).
        split: "train" (synthetic layout, one frame per view) or "test" (ROBI test layout,
            one multi-view scene per pile).
        num_scenes, start_scene: scenes ``start_scene .. start_scene + num_scenes - 1``.
        base_seed: scene ``i`` uses seed ``base_seed + i``.
        output_root: where ``<Obj>_synthetic/``, ``<Obj>/`` and ``models/`` go.
        workers: worker processes (each owns an EGL renderer); 1 = in this process.
        models_root: real ROBI ``.stl`` models to use instead of the procedural ones.
        cache_dir: collision-mesh cache (default ``<output_root>/.cache``).
        write_depth, write_mask: also write depth / mask files in the test layout.
    """

    object: str = "gear"
    split: str = "train"
    num_scenes: int = 200
    start_scene: int = 0
    base_seed: int = 0
    output_root: str = "data/synthetic"
    workers: int = 2
    models_root: str | None = None
    cache_dir: str | None = None
    write_depth: bool = True
    write_mask: bool = True
    engine: EngineConfig = field(default_factory=EngineConfig)

    def __post_init__(self) -> None:
        if self.split not in ("train", "test"):
            raise ValueError(f"DatasetConfig.split: expected 'train' or 'test', got {self.split!r}")
        if self.num_scenes < 0 or self.start_scene < 0:
            raise ValueError("DatasetConfig: num_scenes and start_scene must be >= 0")
        if self.workers < 1:
            raise ValueError(f"DatasetConfig.workers: expected >= 1, got {self.workers}")


@dataclass
class DatasetSummary:
    """What :func:`render_dataset` did.

    Attributes:
        generated: scene indices rendered now. skipped: indices already complete.
        views: views rendered now. seconds: wall time. output_dir: the object's folder.
    """

    generated: list[int]
    skipped: list[int]
    views: int
    seconds: float
    output_dir: Path


def train_stems(index: int, views: int) -> list[str]:
    """Frame stems of training scene ``index``: ``<index:06d>_<view>``."""
    return [f"{index:06d}_{v}" for v in range(views)]


def _output_dir(config: DatasetConfig, robi_name: str) -> Path:
    sensor = get_sensor(config.engine.sensor)
    root = Path(config.output_root)
    if config.split == "train":
        return root / synthetic_dir_name(robi_name, sensor)
    return root / robi_name


def scene_complete(config: DatasetConfig, robi_name: str, index: int) -> bool:
    """Whether scene ``index`` is fully on disk (all frame JSONs / the sensor's list.txt)."""
    out = _output_dir(config, robi_name)
    if config.split == "train":
        return all((out / f"{s}.json").is_file() for s in train_stems(index, config.engine.views))
    return test_scene_complete(out / scene_dir_name(index), get_sensor(config.engine.sensor))


def write_scene(config: DatasetConfig, robi_name: str, index: int, scene: GeneratedScene) -> int:
    """Write a generated scene in the layout of ``config.split``; returns views written."""
    out = _output_dir(config, robi_name)
    n = len(scene.pile.T_world_obj)
    if config.split == "train":
        for stem, view in zip(train_stems(index, len(scene.views)), scene.views):
            o = view.output
            records = [SyntheticInstanceRecord(
                instance_id=i + 1, mask_id=i + 1, visibility=float(o.visibility[i]),
                T_world_obj=scene.pile.T_world_obj[i], bbox_visible=o.boxes_visible[i],
                bbox_full=o.boxes_full[i]) for i in range(n)]
            write_synthetic_frame(out, stem, o.image, o.depth, o.mask, view.K, view.T_world_cam,
                                  records)
    else:
        views = [TestViewRecord(
            stem=f"view_{v}", image=rv.output.image,
            depth_mm=rv.output.depth if config.write_depth else None,
            mask=rv.output.mask if config.write_mask else None, K=rv.K,
            T_world_cam=rv.T_world_cam,
            visibility={i + 1: float(rv.output.visibility[i]) for i in range(n)})
            for v, rv in enumerate(scene.views)]
        write_test_scene(out / scene_dir_name(index), scene.sensor,
                         {i + 1: T for i, T in enumerate(scene.pile.T_world_obj)}, views)
    return len(scene.views)


# Worker state: one mesh + one renderer per process.
_W: dict = {}


def _worker_init(mesh: trimesh.Trimesh, config: DatasetConfig, robi_name: str,
                 cache_dir: str) -> None:
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    _W.update(mesh=mesh, config=config, robi_name=robi_name, cache_dir=cache_dir, renderer=None)


def _worker_scene(index: int) -> tuple[int, int]:
    from dkpmv.data.synthetic.render import PileRenderer

    cfg: DatasetConfig = _W["config"]
    if _W["renderer"] is None:
        sensor = get_sensor(cfg.engine.sensor)
        _W["renderer"] = PileRenderer(*sensor.image_size(cfg.engine.render.scale))
    scene = generate_scene(_W["mesh"], cfg.engine, cfg.base_seed + index, _W["renderer"],
                           cache_dir=Path(_W["cache_dir"]))
    return index, write_scene(cfg, _W["robi_name"], index, scene)


def render_dataset(config: DatasetConfig, progress: bool = True) -> DatasetSummary:
    """Render the scenes of ``config`` that are not complete yet (resumable).

    Writes ``models/`` (mesh + models_info.json) first, computes the collision
    decomposition once, then renders the missing scenes with ``config.workers`` processes
    (spawned, each with its own EGL renderer), showing a tqdm bar.
    """
    from tqdm import tqdm

    from dkpmv.objects import get_object
    from dkpmv.objects.models_info import write_models

    t0 = time.perf_counter()
    obj = get_object(config.object, models_root=config.models_root)
    root = Path(config.output_root)
    root.mkdir(parents=True, exist_ok=True)
    write_models(root / "models", [obj], merge=True)
    cache_dir = Path(config.cache_dir) if config.cache_dir else root / ".cache"
    convex_decomposition(obj.mesh, config.engine.scene.decomposition, cache_dir)
    indices = range(config.start_scene, config.start_scene + config.num_scenes)
    todo = [i for i in indices if not scene_complete(config, obj.robi_name, i)]
    skipped = [i for i in indices if i not in set(todo)]
    done: list[int] = []
    views = 0
    bar = tqdm(total=len(todo), desc=f"{obj.robi_name} {config.split}", unit="scene",
               disable=not progress)
    init_args = (obj.mesh, config, obj.robi_name, str(cache_dir))
    if config.workers == 1 or len(todo) <= 1:
        _worker_init(*init_args)
        try:
            for i in todo:
                idx, nv = _worker_scene(i)
                done.append(idx)
                views += nv
                bar.update()
        finally:
            if _W.get("renderer") is not None:
                _W["renderer"].close()
            _W.clear()
    else:
        # ProcessPoolExecutor (unlike mp.Pool) fails loudly if a worker dies.
        with ProcessPoolExecutor(min(config.workers, len(todo)),
                                 mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                 initargs=init_args) as pool:
            futures = [pool.submit(_worker_scene, i) for i in todo]
            for fut in as_completed(futures):
                idx, nv = fut.result()
                done.append(idx)
                views += nv
                bar.update()
    bar.close()
    return DatasetSummary(generated=sorted(done), skipped=skipped, views=views,
                          seconds=time.perf_counter() - t0,
                          output_dir=_output_dir(config, obj.robi_name))
