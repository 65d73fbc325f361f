"""KeypointNet-SAT benchmark: parameters, forward latency and throughput (crops/s) of the
shipped model configs, CPU and (when available) GPU (:mod:`dkpmv.bench.model`).

    python scripts/bench_model.py                       # tiny + full, batch 1 and 32
    python scripts/bench_model.py --models tiny --batch-sizes 1 8 --gnn edgeconv
"""

from dkpmv.bench.model import main

if __name__ == "__main__":
    main()
