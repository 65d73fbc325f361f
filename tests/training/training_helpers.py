"""Helpers of the training tests (importable by spawned DDP ranks, unlike fixtures)."""

from __future__ import annotations

from pathlib import Path

from config_helpers import compose_config  # noqa: F401  (re-exported to the training tests)

REPO = Path(__file__).resolve().parents[2]


def run_overrides(root: Path, run_dir: Path) -> list[str]:
    """What every test run shares: the Gear set under ``root`` (a quarter of its scenes
    held out), output to ``run_dir``, batches of 4 loaded in the process, one thread."""
    return ["object=gear", f"run_dir={run_dir}", f"data.root={root}", "data.val_fraction=0.25",
            "trainer.batch_size=4", "trainer.num_workers=0", "trainer.num_threads=1"]
