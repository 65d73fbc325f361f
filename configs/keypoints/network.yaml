# Keypoints from the trained KeypointNet-SAT checkpoint (checkpoint= / checkpoints_dir= of
# the evaluation pick it). Schema dkpmv.oracle.NetworkKeypointsNode.
defaults:
  - network_schema
  - _self_
