# Per-view PnP fusion followed by the DKPMV stage-3 refinement.
defaults:
  - pnp_fusion
  - _self_
config:
  refine: true
