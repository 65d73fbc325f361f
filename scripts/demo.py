"""``make demo``: the whole method on the embedded synthetic Gear data, in one command.

Runs the project's own scripts one after another, printing each command so a user can
re-run any step by hand:

1. render a small synthetic Gear training set and 8-view test scenes (ROBI layouts);
2. train ``model=tiny`` for a bounded wall-clock time;
3. evaluate the 4-view and 8-view settings (all solvers on the same keypoints);
4. run ``infer.py`` on one test scene (overlays, BOP CSV);
5. print the AR tables and where the pictures are.

Rendered data and checkpoints are reused when present (every step is resumable), so a
second ``make demo`` skips straight to what is missing.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(args: list[str]) -> None:
    """Run one step, echoing it as a copy-pasteable command; stop the demo if it fails."""
    print(f"\n$ {shlex.join(['python', *args])}", flush=True)
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, *args], cwd=ROOT)
    if proc.returncode != 0:
        sys.exit(f"demo: step failed with exit code {proc.returncode}: {shlex.join(args)}")
    print(f"  ({time.monotonic() - t0:.0f} s)", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--object", default="gear")
    p.add_argument("--out", default="outputs/demo", help="checkpoints, tables and overlays")
    p.add_argument("--data", default="data/synthetic", help="rendered data root")
    p.add_argument("--train-scenes", type=int, default=60, help="training piles to render")
    p.add_argument("--train-views", type=int, default=4, help="frames per training pile")
    p.add_argument("--test-scenes", type=int, default=3, help="8-view test scenes to render")
    p.add_argument("--train-minutes", type=float, default=9.0, help="training time budget")
    p.add_argument("--train-steps", type=int, default=1100,
                   help="optimiser steps (the LR schedule length); the time budget may stop sooner")
    a = p.parse_args()
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    out = Path(a.out)
    run_dir = out / "train" / a.object
    t0 = time.monotonic()

    run(["scripts/render_synthetic.py", f"object={a.object}", "split=train",
         f"num_scenes={a.train_scenes}", f"views={a.train_views}", f"output_root={a.data}"])
    run(["scripts/render_synthetic.py", f"object={a.object}", "split=test",
         f"num_scenes={a.test_scenes}", "views=8", "base_seed=100000", f"output_root={a.data}"])
    run(["scripts/train.py", f"object={a.object}", "model=tiny", f"data.root={a.data}",
         f"trainer.max_steps={a.train_steps}", "trainer.batch_size=16",
         "trainer.warmup_steps=50", f"trainer.val_every={max(a.train_steps // 3, 1)}",
         # One intra-op thread: as fast as two on an idle 2-core CPU for this model, and
         # not 10-30x slower when something else runs (spinning OpenMP threads).
         "trainer.num_threads=1",
         f"trainer.max_time_min={a.train_minutes}", f"run_dir={run_dir}",
         "resume=true" if (run_dir / "last.pt").is_file() else "resume=false"])
    tables = []
    for views in (4, 8):
        eval_dir = out / f"eval_{views}views"
        run(["scripts/eval_robi.py", f"object={a.object}", f"views={views}",
             f"checkpoint={run_dir}", f"data.synthetic_root={a.data}",
             f"data.test_scenes={a.test_scenes}", f"hydra.run.dir={eval_dir}"])
        tables.append((views, eval_dir))
    from dkpmv.data.robi import list_robi_scenes

    scene = list_robi_scenes(Path(a.data), a.object, "ensenso")[0]
    infer_dir = out / "infer"
    run(["scripts/infer.py", f"scene={scene}", f"checkpoint={run_dir}",
         f"hydra.run.dir={infer_dir}"])

    print("\n" + "=" * 78)
    print(f"DKPMV demo finished in {(time.monotonic() - t0) / 60:.1f} min "
          f"(object={a.object}, model=tiny, detector=gt boxes).")
    for views, d in tables:
        print(f"\n## {views} views  ({d})\n")
        print((d / "solvers.md").read_text())
    print(f"\nOverlays (green = within 5 mm / 10 deg): {infer_dir}/overlay_*.png")
    print(f"Keypoint tracks: {infer_dir}/tracks.png")
    print(f"TensorBoard: tensorboard --logdir {out}")


if __name__ == "__main__":
    main()
