# Ablation runner (dkpmv.ablation.run_ablation; schema dkpmv.ablation.AblationRunConfig).
# One command per table of the paper; each trains its variants (resumable: finished runs are
# skipped, interrupted ones resumed), evaluates them and writes
# <out_root>/<ablation>/results.{md,json,csv} (variant x solver rows, recalls + val errors):
#   python scripts/ablation.py ablation=sat      # Table III: SAT on/off x keypoint counts
#   python scripts/ablation.py ablation=gnn      # Table IV: attention vs EdgeConv
#   python scripts/ablation.py ablation=solver   # Table V: every solver on the same keypoints
#   python scripts/ablation.py ablation=views    # 4 vs 8 views (one model)
# Small on a CPU:   ... budget.max_steps=2000 budget.max_time_min=20
# Where data is:    ... "extra_train=['data.root=/data/synth','model=full']" \
#                       "extra_eval=['data.robi_root=/data/ROBI']"   (quote each override)
# GT keypoints:     ... keypoints=oracle [keypoints.sigma_px=3 ...]   (no training at all)
# Show the plan:    ... dry_run=true
# All four:         python scripts/ablation.py -m ablation=sat,gnn,solver,views
defaults:
  - ablations_schema
  - paths: default      # out_root = <paths.outputs_root>/ablation
  - ablation: sat
  - keypoints: null     # null = each evaluation's own (network); oracle = configs/keypoints/oracle.yaml
  - _self_

# Schema dkpmv.ablation.AblationRunConfig holds the defaults (not restated here):
# budget.{max_steps,max_time_min,batch_size}=null (null = configs/train.yaml's trainer.*),
# out_root=<paths.outputs_root>/ablation, extra_train=[] / extra_eval=[] (added to every
# training / evaluation), retrain=false, reevaluate=false, dry_run=false.

hydra:
  run:
    dir: ${out_root}/${ablation.name}/hydra/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${out_root}/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${ablation.name}
  job:
    chdir: false
