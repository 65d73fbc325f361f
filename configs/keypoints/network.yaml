# Keypoints from the trained KeypointNet-SAT checkpoint (checkpoint= / checkpoints_dir= of
# the evaluation pick it). Schema dkpmv.oracle.NetworkKeypointsNode:
#   decoding: null (the checkpoint's) | expectation | hard
#   tta: none | cross | grid  test-time augmentation: 5 or 9 crops per detection, shifted by
#        tta_shift window sides (and scaled by each of tta_scales), fused by the median:
#        python scripts/eval_robi.py checkpoint=pretrained keypoints.tta=grid keypoints.tta_shift=0.04
defaults:
  - network_schema
  - _self_
