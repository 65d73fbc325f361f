# Solver benchmark (scripts/bench_solver.py): simulated ROBI-like multi-view keypoints.
#   python scripts/bench_solver.py               # full setting (make bench)
#   python scripts/bench_solver.py quick=true    # quick setting (make demo)
defaults:
  - bench_solver_schema
  - /solver@solvers.dkpmv: dkpmv
  - /solver@solvers.dkpmv_fast: dkpmv_fast
  - /solver@solvers.dkpmv_no_refine: dkpmv_no_refine
  - /solver@solvers.min3p: min3p
  - /solver@solvers.min3p_refine: min3p_refine
  - /solver@solvers.pnp_fusion: pnp_fusion
  - /solver@solvers.pnp_fusion_refine: pnp_fusion_refine
  - _self_

quick: false
instances: 200          # per setting (full)
quick_instances: 20     # per setting (quick)
seed: 0
views: [4, 8]
num_points: 256
extra_num_points: [32, 512]   # also run these N for the settings in extra_settings
extra_settings: [hard]
quick_settings: [outliers, hard]
oracle: true
symmetry_unaware: [dkpmv]     # in symmetric settings also run these without the group (<name>_nosym)
output_dir: outputs/bench_solver

# Corruptions per setting: fields of dkpmv.pose.simulation.SimulationConfig.
settings:
  clean:
    noise_px: 1.0
    dropout: 0.1
  outliers:
    noise_px: 1.0
    outlier_ratio: 0.3
    dropout: 0.2
  structured:
    noise_px: 1.0
    structured_rot_deg: 1.0
    structured_trans_mm: 1.0
    occlusion_prob: 0.5
  symmetric:             # 6-lobed part, per-view SAT-canonical labels; solvers get the group
    noise_px: 1.0
    outlier_ratio: 0.3
    dropout: 0.2
    symmetry_order: 6
  hard:
    noise_px: 1.0
    outlier_ratio: 0.3
    dropout: 0.2
    structured_rot_deg: 1.0
    structured_trans_mm: 1.0
    occlusion_prob: 0.5

hydra:
  run:
    dir: ${output_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null
  job:
    chdir: false
