# KeypointNet-SAT, tiny: a CPU-trainable model (64 px crops, 2^5 grid = 2 px cells,
# 128 keypoints, narrow ResNet-18-style backbone). 64 px is about the native size of a
# ROBI part in a half-resolution render (a 40 mm part at 500 mm spans ~45 px, x1.5 box),
# so larger crops only upsample; 64 px makes a training step ~4x cheaper than 128 px.
# Only the fields that differ from dkpmv.models.KeypointNetConfig's defaults (= model/full.yaml,
# the paper's model) are set (schema model/schema; a typo fails at composition).
# Parameters: 2.10 M with gnn=attention, 1.98 M with gnn=edgeconv
# (scripts/bench_model.py prints them; docs/benchmarks.md, "Model").
defaults:
  - schema
  - _self_

crop_size: 64
levels: 5
num_keypoints: 128
stem_width: 24
widths: [24, 48, 96, 192]
blocks: [2, 2, 2, 2]
decoder_widths: [96, 48, 32]
node_dim: 64
gnn: ${gnn}
initial_gnn_layers: 2
refine_gnn_layers: 1
embed_stride: 8       # 8x8 embeddings from the stride-8 decoder map (stride 32: 2x2 at 64 px)
