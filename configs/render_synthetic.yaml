# Render ROBI-like synthetic data (DESIGN.md §5, §6):
#   python scripts/render_synthetic.py object=gear split=train num_scenes=200
#   python scripts/render_synthetic.py object=gear split=test num_scenes=9 views=8 sensor=ensenso
#   python scripts/render_synthetic.py object=gear split=test num_scenes=9 sensor=realsense
# Resumable: complete scenes are skipped, so rerun the same command after a kill.
# Scene i uses seed base_seed + i (train: base_seed 0; test: 100000, like eval_robi's
# embedded test set, so test piles never repeat training piles).
# Schema: scripts/render_synthetic.py RenderSyntheticConfig (+ dkpmv.data.synthetic.config).
defaults:
  - render_synthetic_schema
  - object: gear
  - sensor: ensenso
  - _self_

split: train            # train: <Obj>_synthetic/ frames | test: <Obj>/Scene_<k>/
num_scenes: 200
start_scene: 0
base_seed: null         # null: 0 for train, 100000 for test
views: null             # views per pile; null: 4 for train (one frame each), 8 for test
output_root: data/synthetic
workers: 2              # worker processes, each with its own EGL renderer
cache_dir: null         # collision meshes; null = <output_root>/.cache
write_depth: true       # test layout: <Sensor>/Depth/DEPTH_<stem>.png
write_mask: true        # test layout: <Sensor>/Mask/MASK_<stem>.png
progress: true

scene:                  # dkpmv.data.synthetic.config.SceneConfig
  min_instances: 3
  max_instances: 20
  bin_units: diameter
  bin_inner_x: 4.0
  bin_inner_y: 3.2
  bin_wall_height: 1.5
  decomposition: vhacd

camera:                 # CameraConfig (mm, deg)
  min_distance: 300.0
  max_distance: 600.0
  max_tilt: 40.0

render:                 # RenderConfig
  scale: 0.5            # resolution factor (0.5 = 640x512 Ensenso); cam_K is scaled to match
