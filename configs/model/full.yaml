# KeypointNet-SAT, full: the paper's setting (256 px crops, 2^6 grid = 4 px cells,
# 256 keypoints, ResNet-34 layout). Fields map 1:1 onto dkpmv.models.KeypointNetConfig
# (schema model/schema; a typo fails at composition).
# Parameters: 25.28 M with gnn=attention, 24.24 M with gnn=edgeconv
# (scripts/bench_model.py prints them; docs/benchmarks.md, "Model").
defaults:
  - schema
  - _self_

crop_size: 256
levels: 6
initial_bits: 3
num_keypoints: 256
in_channels: 3
stem_width: 64
widths: [64, 128, 256, 512]
blocks: [3, 4, 6, 3]
decoder_widths: [256, 128, 64]
node_dim: 128
knn: 20
gnn: ${gnn}
num_heads: 4
initial_gnn_layers: 3
refine_gnn_layers: 2
position_encoding: true
mask_head: true
embed_stride: 32      # 8x8 keypoint embeddings from the coarsest backbone map (CheckerPose)
teacher_forcing: false
