# The keypoint-quality ladder (issue 8; dkpmv.eval.ladder, schema LadderConfig): the ROBI
# protocol with detector=gt and every solver on the same tracks, from ground-truth keypoints
# to trained networks, every object, 4 and 8 views, Ensenso plus one RealSense row:
#   python scripts/ladder.py                                   # everything (resumable)
#   python scripts/ladder.py objects=[gear] rungs=[oracle_clean] views=[4] extra_rows=[]
#   python scripts/ladder.py "extra_eval=['data.robi_root=/data/ROBI']"
# Its evaluation workers are spawned per cell and import dkpmv from disk: edit the package
# while it runs and the next cell stops with an error (run long ladders from a separate
# checkout, e.g. `git worktree add`, with PYTHONPATH pointing at it).
# Writes <out_dir>/ladder.{md,json,csv} after every cell; each evaluation's own tables are in
# <out_dir>/runs/<rung>/<sensor>_<V>views/<object>/ (finished ones are skipped on a rerun).
# Trained rungs use the newest <checkpoints_dir>/<object>/**/best.pt of that model config,
# else the shipped weights (weights/<object>.pt) of that model; without either the row says
# "no checkpoint" (nothing is trained here).
# Schema defaults (not restated): objects=null (every object; [gear, zigzag] restricts),
# rungs=[oracle_clean, oracle_degraded, trained_tiny, trained_full], views=[4, 8],
# sensors=[ensenso], solvers=null (eval_robi's; the first is the main table's),
# checkpoints_dir=<paths.outputs_root>/train, workers=1, extra_eval=[] (eval_robi overrides
# for every cell, quote each), out_dir=<paths.outputs_root>/ladder, reevaluate=false.
defaults:
  - ladder_schema
  - paths: default
  - _self_

extra_rows:                   # kept when their rung and views are selected
  - {rung: oracle_clean, views: 4, sensor: realsense}

rung_specs:
  oracle_clean:
    label: oracle clean (1 px)
    eval: [keypoints=oracle, keypoints.sigma_px=1.0]
  oracle_degraded:
    label: "oracle degraded (σ 3 px, 20 % outliers, 10 % dropout, 2°/2 mm)"
    eval: [keypoints=oracle, keypoints.sigma_px=3.0, keypoints.outlier_fraction=0.2,
           keypoints.dropout=0.1, keypoints.rot_deg=2.0, keypoints.trans_mm=2.0]
  trained_tiny:
    label: trained tiny
    eval: [keypoints=network]
    model: tiny
  trained_full:
    label: trained full
    eval: [keypoints=network]
    model: full

hydra:
  run:
    dir: ${out_dir}/hydra/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
