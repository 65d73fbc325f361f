"""Throughput of the synthetic engine (``scripts/bench_render.py``).

Measures, per resolution scale: (1) rendering alone, views/s in one process (full pass +
per-instance solo passes for masks/visibility + sensor model); (2) physics alone, s/pile;
(3) end to end with ``render_dataset`` (physics + render + files, ``workers`` processes),
scenes/s and views/s. :func:`main` prints a Markdown table and writes JSON (``out_json``
or the Hydra run dir).
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dkpmv.data.sensors import sensor_spec
from dkpmv.data.synthetic.config import EngineConfig, RenderConfig, SceneConfig
from dkpmv.data.synthetic.engine import DatasetConfig, render_dataset
from dkpmv.io import atomic_write_json

__all__ = ["BenchRenderConfig", "bench", "main", "register_configs", "table"]


@dataclass
class BenchRenderConfig:
    """Schema of the benchmark (no yaml: everything is overridable on the command line)."""

    object: str = "gear"
    sensor: str = "ensenso"
    scales: list[float] = field(default_factory=lambda: [1.0, 0.5])
    scenes: int = 4
    views: int = 8
    workers: int = 2
    min_instances: int = 3
    max_instances: int = 20
    decomposition: str = "vhacd"
    seed: int = 0
    out_json: str | None = None


def register_configs() -> None:
    """Register :class:`BenchRenderConfig` as the config ``bench_render`` (no yaml)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="bench_render", node=BenchRenderConfig)


def bench(cfg: BenchRenderConfig) -> dict:
    """Run the benchmark; returns the JSON-able result dict."""
    from dkpmv.data.synthetic.cameras import sample_camera_poses
    from dkpmv.data.synthetic.config import CameraConfig
    from dkpmv.data.synthetic.physics import convex_decomposition, simulate_pile
    from dkpmv.data.synthetic.render import PileRenderer
    from dkpmv.objects import get_object

    obj = get_object(cfg.object)
    sensor = sensor_spec(cfg.sensor)
    scene_cfg = SceneConfig(min_instances=cfg.min_instances, max_instances=cfg.max_instances,
                            decomposition=cfg.decomposition)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / ".cache"
        t = time.perf_counter()
        convex_decomposition(obj.mesh, cfg.decomposition, cache)
        decomposition_s = time.perf_counter() - t
        piles, phys_s = [], []
        for i in range(cfg.scenes):
            t = time.perf_counter()
            piles.append(simulate_pile(obj.mesh, scene_cfg, np.random.default_rng([cfg.seed, i]),
                                       cache_dir=cache))
            phys_s.append(time.perf_counter() - t)
        instances = float(np.mean([len(p.T_world_obj) for p in piles]))
        for scale in cfg.scales:
            K = sensor.K(scale)
            w, h = sensor.image_size(scale)
            renderer = PileRenderer(w, h)
            render_s = 0.0
            for i, pile in enumerate(piles):
                rng = np.random.default_rng([cfg.seed, i, 1])
                T = sample_camera_poses(cfg.views, CameraConfig(), rng, K=K,
                                        aim_pixel=((w - 1) / 2, (h - 1) / 2))
                t = time.perf_counter()
                renderer.render_views(obj.mesh, pile.T_world_obj, pile.bin.meshes(), K, T,
                                      RenderConfig(scale=scale), rng, sensor.grayscale)
                render_s += time.perf_counter() - t
            renderer.close()
            engine = EngineConfig(sensor=sensor, views=cfg.views, scene=scene_cfg,
                                  render=RenderConfig(scale=scale))
            ds = DatasetConfig(object=cfg.object, split="test", num_scenes=cfg.scenes,
                               base_seed=cfg.seed, output_root=str(Path(tmp) / f"s{scale}"),
                               workers=cfg.workers, cache_dir=str(cache), engine=engine)
            t = time.perf_counter()
            summary = render_dataset(ds, progress=False)
            e2e_s = time.perf_counter() - t
            rows.append({
                "scale": scale, "width": w, "height": h,
                "render_views_per_s_1proc": cfg.scenes * cfg.views / render_s,
                "e2e_scenes_per_s": len(summary.generated) / e2e_s,
                "e2e_views_per_s": summary.views / e2e_s,
                "e2e_seconds": e2e_s,
            })
    return {
        "object": obj.robi_name, "sensor": sensor.name, "scenes": cfg.scenes,
        "views_per_scene": cfg.views, "workers": cfg.workers,
        "mean_instances": instances, "decomposition": cfg.decomposition,
        "decomposition_s_first_time": decomposition_s,
        "physics_s_per_pile": float(np.mean(phys_s)), "rows": rows,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs", "config": asdict(cfg),
    }


def table(result: dict) -> str:
    """Markdown summary of :func:`bench`'s result."""
    lines = [
        f"{result['object']}, {result['sensor']}, {result['scenes']} piles x "
        f"{result['views_per_scene']} views, {result['mean_instances']:.1f} instances/pile, "
        f"physics {result['physics_s_per_pile']:.2f} s/pile ({result['decomposition']}; "
        f"decomposition once: {result['decomposition_s_first_time']:.1f} s), "
        f"end to end with {result['workers']} workers",
        "",
        "| scale | image | render views/s (1 process) | e2e scenes/s | e2e views/s |",
        "|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        lines.append(f"| {r['scale']} | {r['width']}x{r['height']} | "
                     f"{r['render_views_per_s_1proc']:.2f} | {r['e2e_scenes_per_s']:.3f} | "
                     f"{r['e2e_views_per_s']:.2f} |")
    return "\n".join(lines)


def main(cfg) -> Path:
    """Run the benchmark for a composed ``bench_render`` cfg, print the table, write the
    JSON (``out_json``, else ``bench_render.json`` in the Hydra run dir); returns its path."""
    from hydra.core.hydra_config import HydraConfig

    from dkpmv.io import to_container

    config = BenchRenderConfig(**to_container(cfg))
    result = bench(config)
    print(table(result))
    out = Path(config.out_json) if config.out_json else (
        Path(HydraConfig.get().runtime.output_dir) / "bench_render.json")
    atomic_write_json(out, result)
    print(f"wrote {out}")
    return out
