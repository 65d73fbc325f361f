# make demo (scripts/demo.py): render the embedded Gear test set, evaluate the shipped
# weights at 4 and 8 views, infer one scene, a short training run, the AR tables.
#   python scripts/demo.py                   # what make demo runs
#   python scripts/demo.py train_minutes=15  # a longer from-scratch run
#   python scripts/demo.py train_minutes=0   # shipped weights only
# Schema (fields and defaults): dkpmv.demo.DemoConfig.
defaults:
  - demo_schema
  - paths: default
  - _self_

hydra:
  run:
    dir: ${out}
  job:
    chdir: false
