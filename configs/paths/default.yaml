# Where things are (schema dkpmv.paths.PathsConfig): every config that reads or writes
# data, outputs or weights interpolates these, e.g. paths.outputs_root=/scratch/dkpmv.
defaults:
  - paths_schema
  - _self_

data_root: data          # ROBI-layout data: <data_root>/synthetic holds the synthetic sets
outputs_root: outputs    # runs: <outputs_root>/train, /eval, /infer, /ablation, /ladder
weights: null            # the shipped weights folder; null = $DKPMV_WEIGHTS, else weights/
models_root: null        # real ROBI <Obj>.stl meshes; null = procedural CAD models
