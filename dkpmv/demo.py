"""``make demo`` (``scripts/demo.py``): the method on the embedded synthetic Gear data.

Runs the project's own scripts one after another, printing each command so a user can
re-run any step by hand:

1. render the embedded 8-view Gear test scenes (ROBI layout; the test split's seeds,
   ``SPLIT_BASE_SEED["test"]`` + i);
2. evaluate the shipped weights (``weights/gear.pt``, ``checkpoint=pretrained``) at 4 and
   8 views, every solver on the same keypoints;
3. run ``infer.py`` with them on one test scene (overlays, BOP CSV), boxes from the
   shipped built-in detector (``detector=learned``) where the object has one;
4. demonstrate training: render a small training set and train ``model=tiny`` from
   scratch for a few minutes, then evaluate it at 4 views;
5. print the AR tables, the shipped model beside the short run, and where the pictures are.

Rendered data and the demo's checkpoint are reused when present (every step is
resumable), so a second ``make demo`` skips straight to what is missing. How the shipped
weights were made: ``weights/manifest.json`` and README "Shipped weights".
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: the repository root: the steps run its scripts/ (a source checkout, as ``make demo``)
ROOT = Path(__file__).resolve().parents[1]


def run(args: list[str]) -> None:
    """Run one step, echoing it as a copy-pasteable command; stop the demo if it fails."""
    print(f"\n$ {shlex.join(['python', *args])}", flush=True)
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, *args], cwd=ROOT)
    if proc.returncode != 0:
        sys.exit(f"demo: step failed with exit code {proc.returncode}: {shlex.join(args)}")
    print(f"  ({time.monotonic() - t0:.0f} s)", flush=True)


def _row(eval_dir: Path, object_name: str) -> dict[str, float]:
    table = json.loads((eval_dir / "results_dkpmv.json").read_text())
    return table["rows"][object_name]


@dataclass
class DemoConfig:
    """Schema of configs/demo.yaml (``python scripts/demo.py train_minutes=15``).

    Attributes:
        object: the object shown (its shipped weights must exist).
        out: checkpoints, tables and overlays (default ``<paths.outputs_root>/demo``).
        data: the rendered test data root (default ``<paths.data_root>/synthetic``).
        test_scenes: 8-view test scenes (10 = the embedded test set of the manifest).
        train_scenes: training piles rendered for the short run; train_views: frames each.
        train_minutes: time budget of the from-scratch training run (0: skip it).
        train_steps: optimiser steps (the LR schedule length); the time budget anneals sooner.
        paths: the ``paths`` group.
    """

    object: str = "gear"
    out: str = "${paths.outputs_root}/demo"
    data: str = "${paths.data_root}/synthetic"
    test_scenes: int = 10
    train_scenes: int = 60
    train_views: int = 4
    train_minutes: float = 5.0
    train_steps: int = 1000
    paths: Any = None


def register_configs() -> None:
    """Register ``demo_schema`` and the ``paths`` group's schema."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.paths import register_configs as register_paths

    ConfigStore.instance().store(name="demo_schema", node=DemoConfig)
    register_paths()


def main(a: Any) -> None:
    """``scripts/demo.py [object=gear] [train_minutes=5] ...`` (see the module doc)."""
    from dkpmv.data.synthetic.config import SPLIT_BASE_SEED

    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    out = Path(a.out)
    run_dir = out / "train" / a.object
    t0 = time.monotonic()
    common = [f"data.synthetic_root={a.data}", f"data.test_scenes={a.test_scenes}"]

    run(["scripts/render_synthetic.py", f"object={a.object}", "split=test",
         f"num_scenes={a.test_scenes}", "views=8", f"base_seed={SPLIT_BASE_SEED['test']}",
         f"output_root={a.data}"])
    shipped = []
    for views in (4, 8):
        eval_dir = out / f"eval_shipped_{views}views"
        run(["scripts/eval_robi.py", f"object={a.object}", f"views={views}",
             "checkpoint=pretrained", *common, f"hydra.run.dir={eval_dir}"])
        shipped.append((views, eval_dir))
    from dkpmv.data.robi import list_robi_scenes
    from dkpmv.models.zoo import read_manifest
    from dkpmv.objects import get_object

    robi_name = get_object(a.object).robi_name
    scene = list_robi_scenes(Path(a.data), robi_name, "ensenso")[0]
    infer_dir = out / "infer"
    # images and cameras only: the shipped built-in detector where the object has one
    from dkpmv.models.zoo import weights_dir

    has_detector = (weights_dir() / f"detector_{a.object}.pt").is_file()
    detector = "detector=learned" if has_detector else "detector=gt"
    run(["scripts/infer.py", f"scene={scene}", "checkpoint=pretrained", f"object={a.object}",
         detector, f"hydra.run.dir={infer_dir}"])

    trained_dir = out / "eval_trained_4views"
    if a.train_minutes > 0:
        run(["scripts/render_synthetic.py", f"object={a.object}", "split=train",
             f"num_scenes={a.train_scenes}", f"views={a.train_views}",
             f"output_root={out / 'train_data'}"])
        run(["scripts/train.py", f"object={a.object}", "model=tiny",
             f"data.root={out / 'train_data'}",
             f"trainer.max_steps={a.train_steps}", "trainer.batch_size=16",
             "trainer.warmup_steps=50", f"trainer.val_every={max(a.train_steps // 2, 1)}",
             "trainer.num_workers=0",
             # One intra-op thread: as fast as two on an idle 2-core CPU for this model, and
             # not 10-30x slower when something else runs (spinning OpenMP threads).
             "trainer.num_threads=1",
             f"trainer.max_time_min={a.train_minutes}", f"run_dir={run_dir}",
             "resume=true" if (run_dir / "last.pt").is_file() else "resume=false"])
        run(["scripts/eval_robi.py", f"object={a.object}", "views=4",
             f"checkpoint={run_dir}", *common, "solvers=[dkpmv]",
             f"hydra.run.dir={trained_dir}"])

    print("\n" + "=" * 78)
    print(f"DKPMV demo finished in {(time.monotonic() - t0) / 60:.1f} min "
          f"(object={a.object}, detector=gt boxes, {a.test_scenes} test scenes).")
    for views, d in shipped:
        print(f"\n## Shipped weights, {views} views  ({d})\n")
        print((d / "solvers.md").read_text())
    entry = read_manifest().get(a.object)
    print("\n## The shipped model beside this demo's short run (solver dkpmv, 4 views)\n")
    print("| keypoint weights | training | ADD | (5mm,10°) | (2mm,3°) | kp err px |")
    print("|---|---|---|---|---|---|")
    rows = [(f"weights/{a.object}.pt (shipped)",
             f"{entry.train_minutes:.0f} min, {entry.steps} steps" if entry else "?",
             shipped[0][1])]
    if a.train_minutes > 0:
        rows.append((f"{run_dir} (this demo)", f"≤ {a.train_minutes:g} min from scratch",
                     trained_dir))
    for label, how, d in rows:
        r = _row(d, a.object)
        print(f"| {label} | {how} | {r['add']:.1f} | {r['rt_5_10']:.1f} | {r['rt_2_3']:.1f} "
              f"| {r.get('kp_err', float('nan')):.2f} |")
    print(f"\nOverlays ({detector}; green = within 5 mm / 10 deg): {infer_dir}/overlay_*.png")
    print(f"Keypoint tracks: {infer_dir}/tracks.png")
    print(f"TensorBoard: tensorboard --logdir {out}")
    if entry:
        print(f"\nReproduce the shipped weights: {entry.render_command}\n  then {entry.command}")

