# Multi-view instance matching (dkpmv.matching.config.MatchingConfig; DESIGN.md §1 step 3).
# hydra.utils.instantiate(cfg.matching) -> MultiViewMatcher(config=MatchingConfig(...)).
# The schema multiview_schema (dkpmv.schemas) holds every field at its dataclass default
# (the fields are documented there); change one with matching.config.<field>=..., e.g.
# matching.config.statistic=quantile matching.config.quantile=0.25; a typo fails at
# composition naming the key.
defaults:
  - multiview_schema
  - _self_
