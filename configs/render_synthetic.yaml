# Render ROBI-like synthetic data (DESIGN.md §5, §6):
#   python scripts/render_synthetic.py object=gear split=train num_scenes=200
#   python scripts/render_synthetic.py object=gear split=test num_scenes=9 views=8 sensor=ensenso
#   python scripts/render_synthetic.py object=gear split=test num_scenes=9 sensor=realsense
#   python scripts/render_synthetic.py object=gear paths.models_root=/data/ROBI/models  # real meshes
# Resumable: complete scenes are skipped, so rerun the same command after a kill.
# Scene i uses seed base_seed + i (null: dkpmv.data.synthetic.config.SPLIT_BASE_SEED, 0 for
# train and 100000 for test, so test piles never repeat training piles).
# Schema (fields and defaults): dkpmv.data.synthetic.render_synthetic.RenderSyntheticConfig;
# scene / camera / render are SceneConfig / CameraConfig / RenderConfig
# (dkpmv.data.synthetic.config): set any of their fields, e.g. scene.max_instances=10.
defaults:
  - render_synthetic_schema
  - object: gear
  - sensor: ensenso
  - paths: default      # output_root=<paths.data_root>/synthetic, meshes: paths.models_root
  - _self_

render:                 # RenderConfig; the other fields: the dataclass defaults
  scale: 0.5            # resolution factor (0.5 = 640x512 Ensenso); cam_K is scaled to match

hydra:
  run:                  # Hydra's own default, under paths.outputs_root
    dir: ${paths.outputs_root}/${now:%Y-%m-%d}/${now:%H-%M-%S}
