# Solver benchmark (scripts/bench_solver.py): simulated ROBI-like multi-view keypoints.
#   python scripts/bench_solver.py               # full setting (make bench)
#   python scripts/bench_solver.py quick=true    # quick setting (make demo)
#   python scripts/bench_solver.py fig4=true     # Fig. 4: accuracy and time vs N keypoints
# Schema (fields and defaults): dkpmv.bench.solver.BenchSolverConfig; this file sets only
# what differs. Results go to output_dir (default <paths.outputs_root>/bench_solver).
defaults:
  - bench_solver_schema
  - paths: default
  - /solver@solvers.dkpmv: dkpmv
  - /solver@solvers.dkpmv_fast: dkpmv_fast
  - /solver@solvers.dkpmv_no_refine: dkpmv_no_refine
  - /solver@solvers.dkpmv_fixed: dkpmv_fixed
  - /solver@solvers.dkpmv_tight: dkpmv_tight
  - /solver@solvers.dkpmv_coord: dkpmv_coord
  - /solver@solvers.dkpmv_scipy: dkpmv_scipy
  - /solver@solvers.dkpmv_paper_score: dkpmv_paper_score
  - /solver@solvers.min3p: min3p
  - /solver@solvers.min3p_refine: min3p_refine
  - /solver@solvers.min3p_plain: min3p_plain
  - /solver@solvers.min3p_plain_refine: min3p_plain_refine
  - /solver@solvers.pnp_fusion: pnp_fusion
  - /solver@solvers.pnp_fusion_refine: pnp_fusion_refine
  - _self_

extra_num_points: [32, 512]
extra_settings: [hard]
quick_settings: [outliers, hard]
symmetry_unaware: [dkpmv]
fig4_solvers: [dkpmv, dkpmv_no_refine, min3p, min3p_plain, min3p_plain_refine]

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
  noisy:                 # issue 10's "within reach" regime: network-like keypoints
    noise_px: 3.0
    outlier_ratio: 0.2
    dropout: 0.1
    structured_rot_deg: 3.0
    structured_trans_mm: 3.0
  harsh:                 # issue 10's harsh regime
    noise_px: 4.0
    outlier_ratio: 0.3
    dropout: 0.1
    structured_rot_deg: 5.0
    structured_trans_mm: 5.0

hydra:
  run:
    dir: ${output_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}
  output_subdir: null
  job:
    chdir: false
