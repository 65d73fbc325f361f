"""KeypointNet-SAT benchmark: parameters, forward latency and throughput (crops/s) of the
shipped model configs, CPU and (when available) GPU (:mod:`dkpmv.bench.model`).

    python scripts/bench_model.py                       # tiny + full, batch 1 and 32
    python scripts/bench_model.py models=[tiny] batch_sizes=[1,8] gnn=edgeconv threads=1
    python scripts/bench_model.py models=[tiny] batch_sizes=[16] threads=1 \
      'train_modes=[eager,channels_last,bf16_autocast,compile]'   # + training steps
"""

import hydra
from omegaconf import DictConfig

from dkpmv.bench.model import main as bench_model
from dkpmv.bench.model import register_configs

register_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="bench_model")
def main(cfg: DictConfig) -> None:
    bench_model(cfg)


if __name__ == "__main__":
    main()
