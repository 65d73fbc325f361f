# KeypointNet-SAT benchmark (scripts/bench_model.py): parameters, latency, crops/s.
#   python scripts/bench_model.py                          # tiny + full, batch 1 and 32
#   python scripts/bench_model.py models=[tiny] batch_sizes=[1,8] gnn=edgeconv threads=1
#   python scripts/bench_model.py models=[tiny] batch_sizes=[16] threads=1 \
#     'train_modes=[eager,channels_last,bf16_autocast,compile]'   # + one training step each way
# Schema (fields and defaults): dkpmv.bench.model.BenchModelConfig.
defaults:
  - bench_model_schema
  - paths: default
  - _self_

hydra:
  run:
    dir: ${paths.outputs_root}/bench_model/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
