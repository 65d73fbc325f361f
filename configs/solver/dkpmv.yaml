# The DKPMV three-stage solver (stage 1 view-pair RANSAC + DLT, stage 2 Umeyama RANSAC,
# stage 3 robust reprojection refinement), at the defaults of dkpmv.pose.SolverConfig.
# Every solver yaml selects a name of dkpmv.pose.factory.SOLVERS through its schema
# (<name>_schema, dkpmv.pose.schemas) and sets only the config fields it changes, e.g.
# solver.config.tau1_px=6 on the command line.
defaults:
  - dkpmv_schema
  - _self_
