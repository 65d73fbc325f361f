# Ground-truth keypoint oracle (dkpmv.oracle.OracleKeypointSource): the GT pose's model
# keypoints projected into every view, labelled per view as a SAT-trained network labels
# them, with controlled degradation. No checkpoint, no training:
#   python scripts/eval_robi.py keypoints=oracle object=gear views=4           # clean (1 px)
#   python scripts/eval_robi.py keypoints=oracle keypoints.sigma_px=3 keypoints.outlier_fraction=0.2 \
#       keypoints.dropout=0.1 keypoints.rot_deg=2 keypoints.trans_mm=2            # degraded
# Schema dkpmv.oracle.OracleKeypointsNode: name (oracle) plus every dkpmv.oracle.OracleConfig
# field at its default (see its docstring; the defaults are the clean 1 px oracle).
defaults:
  - oracle_schema
  - _self_
