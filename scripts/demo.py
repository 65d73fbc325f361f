"""``make demo``: the method on the embedded synthetic Gear data, in one command: render
test scenes, evaluate the shipped weights, infer one scene, a short training run, the AR
tables (:mod:`dkpmv.demo`; configs/demo.yaml lists the options).

    python scripts/demo.py                  # what make demo runs
    python scripts/demo.py train_minutes=0  # shipped weights only
"""

import hydra
from omegaconf import DictConfig

from dkpmv.demo import main as demo
from dkpmv.demo import register_configs

register_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="demo")
def main(cfg: DictConfig) -> None:
    demo(cfg)


if __name__ == "__main__":
    main()
