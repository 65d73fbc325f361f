# Ground-truth keypoint oracle (dkpmv.oracle.OracleKeypointSource): the GT pose's model
# keypoints projected into every view, labelled per view as a SAT-trained network labels
# them, with controlled degradation. No checkpoint, no training:
#   python scripts/eval_robi.py keypoints=oracle object=gear views=4           # clean (1 px)
#   python scripts/eval_robi.py keypoints=oracle keypoints.sigma_px=3 keypoints.outlier_fraction=0.2 \
#       keypoints.dropout=0.1 keypoints.rot_deg=2 keypoints.trans_mm=2            # degraded
# Schema dkpmv.oracle.OracleKeypointsNode (fields of dkpmv.oracle.OracleConfig).
defaults:
  - oracle_schema
  - _self_

name: oracle
sat: true                 # per-view SAT-canonical labels (false: the raw pose)
num_keypoints: 256        # obj.keypoints(N)
sigma_px: 1.0             # Gaussian noise per image coordinate, px ("oracle clean (1 px)")
outlier_fraction: 0.0     # keypoints replaced by uniform positions in the crop window
dropout: 0.0              # visible keypoints marked invisible
rot_deg: 0.0              # per-view pose error: rotation (random axis), degrees
trans_mm: 0.0             # ... and translation (random direction), mm
visibility: occlusion     # occlusion (mask + depth, roi where no mask) | roi (crop window)
seed: 0                   # with the scene seed, view and instance id
