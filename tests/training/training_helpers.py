"""Helpers of the training tests (importable by spawned DDP ranks, unlike fixtures)."""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir

REPO = Path(__file__).resolve().parents[2]


def compose_config(name: str, overrides: list[str]):
    """``configs/<name>.yaml`` composed with ``overrides`` (schemas registered by the caller)."""
    with initialize_config_dir(config_dir=str(REPO / "configs"), version_base="1.3"):
        return compose(name, overrides=overrides)


def run_overrides(root: Path, run_dir: Path) -> list[str]:
    """What every test run shares: the Gear set under ``root`` (a quarter of its scenes
    held out), output to ``run_dir``, batches of 4 loaded in the process, one thread."""
    return ["object=gear", f"run_dir={run_dir}", f"data.root={root}", "data.val_fraction=0.25",
            "trainer.batch_size=4", "trainer.num_workers=0", "trainer.num_threads=1"]
